//! The cache key of a factorised force system: stable hashes of the grid, the body, the
//! kernel and the fluid operator it was built from.

use super::*;

/// FNV-1a 64-bit hash, stable across platforms and versions (cache keys).
#[derive(Clone, Copy, Debug)]
pub struct Fnv64(u64);

impl Default for Fnv64 {
    fn default() -> Self {
        Fnv64(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv64 {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn write_u64(&mut self, v: u64) {
        for b in v.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    pub fn write_f64(&mut self, v: f64) {
        self.write_u64(v.to_bits());
    }
    pub fn write_str(&mut self, s: &str) {
        self.write_u64(s.len() as u64);
        for b in s.bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    pub fn finish(&self) -> u64 {
        self.0
    }
}

/// Hash of the grid's node coordinates.
pub fn grid_fingerprint(grid: &Grid) -> u64 {
    let mut h = Fnv64::new();
    for a in &grid.axes {
        h.write_u64(a.nodes.len() as u64);
        for &x in &a.nodes {
            h.write_f64(x);
        }
    }
    h.finish()
}

/// Hash of the body's points and weights.
pub fn body_fingerprint(body: &Body) -> u64 {
    let mut h = Fnv64::new();
    h.write_u64(body.n_points() as u64);
    for (p, w) in body.points.iter().zip(&body.area_weights) {
        p.iter().for_each(|&x| h.write_f64(x));
        h.write_f64(*w);
    }
    h.finish()
}

/// Version of the factor layout and of the force-system definition (part of the key).
pub use crate::packed::FACTOR_FORMAT;

/// Cache key of a factorised force system.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct IbKey {
    pub grid: u64,
    pub body: u64,
    pub kernel: u64,
    pub operator: u64,
    pub format: u64,
}

impl IbKey {
    pub fn new(grid: &Grid, body: &Body, kernel: Kernel, operator_fingerprint: u64) -> IbKey {
        IbKey {
            grid: grid_fingerprint(grid),
            body: body_fingerprint(body),
            kernel: kernel.id(),
            operator: operator_fingerprint,
            format: FACTOR_FORMAT,
        }
    }
    /// A file-name-safe hexadecimal form.
    pub fn to_hex(&self) -> String {
        let mut h = Fnv64::new();
        for v in [
            self.grid,
            self.body,
            self.kernel,
            self.operator,
            self.format,
        ] {
            h.write_u64(v);
        }
        format!(
            "ib{}-{:016x}-{:016x}-{:x}-{:016x}-{:016x}",
            self.format,
            self.grid,
            self.body,
            self.kernel,
            self.operator,
            h.finish()
        )
    }
}

/// Fingerprint of the fluid solver's `K = *1 Delta_1 (a + b Delta_1)` on `grid`.
pub fn operator_fingerprint(grid: &Grid, coef: KCoef) -> u64 {
    let mut h = Fnv64::new();
    h.write_str("fdm K = *1 Delta_1 (a + b Delta_1), interior edges, Coulomb gauge");
    h.write_u64(grid_fingerprint(grid));
    h.write_f64(coef.a);
    h.write_f64(coef.b);
    h.finish()
}
