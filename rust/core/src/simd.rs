//! The vector width of the solver's own loops, chosen at run time.
//!
//! A portable build targets baseline x86-64 (SSE2, two doubles per instruction). The
//! hot loops here (the tridiagonal line solves, the stencils, the force-system solves)
//! are written once as plain Rust over slices inside [`wide!`], which compiles each
//! body three times (for AVX-512, for AVX2 + FMA and for the baseline) and calls the
//! widest one the CPU reports (`std`'s feature detection, once per process). The
//! compiler vectorises each copy at its width; it introduces no fused multiply-add
//! (Rust does not contract `a * b + c`), so every width computes the same numbers bit
//! for bit.

use std::sync::OnceLock;

/// The instruction sets [`wide!`] compiles for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    /// x86-64 baseline (SSE2), or any other architecture.
    Baseline,
    /// AVX2 and FMA (x86-64-v3).
    Avx2,
    /// AVX-512 F/VL/DQ/BW (x86-64-v4).
    Avx512,
}

/// The widest instruction set of this CPU (detected once).
pub fn level() -> Level {
    static LEVEL: OnceLock<Level> = OnceLock::new();
    *LEVEL.get_or_init(detect)
}

fn detect() -> Level {
    if std::env::var_os("SPANBO_SIMD").is_some_and(|v| v == "baseline") {
        return Level::Baseline;
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            return Level::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// Makes this thread's vector arithmetic treat subnormal numbers as zero, as inputs and
/// as results (the FTZ and DAZ bits of x86-64's MXCSR; nothing elsewhere). A flow's
/// far field decays towards zero and, within the first 1500 steps of a quick run, holds
/// values below `f64::MIN_POSITIVE` (2.2e-308), on which Intel CPUs take a microcode
/// assist of about a hundred cycles per instruction; flushed, they cost what any number
/// costs. Results change only where a number below 2.2e-308 would have been kept. The
/// threads of a [`pool_builder`] pool call this as they start.
pub fn flush_subnormals() {
    #[cfg(target_arch = "x86_64")]
    {
        const FTZ: u32 = 1 << 15;
        const DAZ: u32 = 1 << 6;
        let mut csr: u32 = 0;
        // Safety: stmxcsr / ldmxcsr read and write the 32-bit word given; only the two
        // flush bits are set, the rounding mode and exception masks are kept.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags));
            csr |= FTZ | DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, preserves_flags));
        }
    }
}

/// A builder of the solver's thread pool: each of its threads flushes subnormal numbers
/// ([`flush_subnormals`]) from its start.
pub fn pool_builder() -> rayon::ThreadPoolBuilder {
    rayon::ThreadPoolBuilder::new().start_handler(|_| flush_subnormals())
}

/// Whether this thread flushes subnormal numbers ([`flush_subnormals`]).
pub fn subnormals_flushed() -> bool {
    std::hint::black_box(f64::MIN_POSITIVE) / std::hint::black_box(4.0) == 0.0
}

/// The name of [`level`]: `"avx512"`, `"avx2"` or `"baseline"`.
pub fn width_name() -> &'static str {
    match level() {
        Level::Avx512 => "avx512",
        Level::Avx2 => "avx2",
        Level::Baseline => "baseline",
    }
}

/// Doubles per vector register at [`level`].
pub fn f64_lanes() -> usize {
    match level() {
        Level::Avx512 => 8,
        Level::Avx2 => 4,
        Level::Baseline => 2,
    }
}

/// Defines a function whose body runs compiled for the widest instruction set of the
/// CPU ([`level`]). The body is plain Rust; keep its loops over slices so that they
/// vectorise, and write repeated expressions as `macro_rules!` rather than closures: a
/// closure is compiled without the body's target features and, if not inlined, runs at
/// the baseline width. Setting the environment variable `SPANBO_SIMD=baseline` forces the
/// baseline copy (to compare widths).
#[macro_export]
macro_rules! wide {
    ($(#[$m:meta])* $vis:vis fn $name:ident $(<$($lt:lifetime),*>)? ($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name $(<$($lt),*>)? ($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body $(<$($lt),*>)? ($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn v4 $(<$($lt),*>)? ($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn v3 $(<$($lt),*>)? ($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            match $crate::simd::level() {
                // Safety: the CPU has these features (`level` detected them).
                #[cfg(target_arch = "x86_64")]
                $crate::simd::Level::Avx512 => unsafe { v4($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                $crate::simd::Level::Avx2 => unsafe { v3($($arg),*) },
                _ => body($($arg),*),
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::wide! {
        fn poly(x: &[f64], out: &mut [f64]) {
            for (o, v) in out.iter_mut().zip(x) {
                *o = v * 1.5 - 0.25 * v * v + 1.0 / (1.0 + v * v);
            }
        }
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn flushed_threads_read_and_make_subnormals_as_zero() {
        let tiny = std::hint::black_box(f64::MIN_POSITIVE);
        let sub = std::hint::black_box(tiny / 4.0);
        assert!(
            sub > 0.0 && sub < f64::MIN_POSITIVE,
            "this thread keeps subnormals"
        );
        let (made, read, normal) = std::thread::spawn(move || {
            flush_subnormals();
            let made = std::hint::black_box(tiny) / std::hint::black_box(4.0);
            let read = std::hint::black_box(sub) * std::hint::black_box(1.0);
            let normal = std::hint::black_box(tiny) * std::hint::black_box(3.0);
            (made, read, normal)
        })
        .join()
        .unwrap();
        assert_eq!(made, 0.0, "a subnormal result is flushed");
        assert_eq!(read, 0.0, "a subnormal input reads as zero");
        assert_eq!(
            normal,
            3.0 * f64::MIN_POSITIVE,
            "normal numbers are untouched"
        );
        assert!(!subnormals_flushed());
        // The flag belongs to the thread that set it.
        assert!(std::hint::black_box(tiny) / 4.0 > 0.0);
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn every_thread_of_a_solver_pool_flushes_subnormals() {
        let pool = pool_builder().num_threads(3).build().unwrap();
        assert_eq!(pool.broadcast(|_| subnormals_flushed()), vec![true; 3]);
        assert!(!subnormals_flushed());
    }

    #[test]
    fn dispatched_loops_compute_what_the_plain_loop_does() {
        let x: Vec<f64> = (0..1003).map(|i| (i as f64 * 0.37).sin() * 1e3).collect();
        let plain: Vec<f64> = x
            .iter()
            .map(|v| v * 1.5 - 0.25 * v * v + 1.0 / (1.0 + v * v))
            .collect();
        let mut fast = vec![0.0; x.len()];
        poly(&x, &mut fast);
        assert_eq!(plain, fast);
        assert!(["avx512", "avx2", "baseline"].contains(&width_name()));
        assert!(f64_lanes() >= 2);
    }
}
