//! Forces on the body, force coefficients and their post-processing.
//!
//! * Force of the fluid on the body: `F = -rho sum_l w_l f_l`, with `f_l` the implicit
//!   boundary force at point `l` (force per unit mass exerted by the body on the fluid,
//!   an acceleration density, see [`crate::ib`]) and `w_l = dA_l h` its volume weight.
//! * Coefficients `C = F / (0.5 rho U^2 S)` with `S = c b = 2`: `C_D` along the free
//!   stream (`x`), `C_L` normal to it (`y`), `C_S` along the span (`z`).
//! * Post-processing (METHOD.md section 1): the start-up transient `t < t_skip` is dropped;
//!   means are over whole periods `T = pi / k` of the spanwise motion
//!   `z_c = A sin 2kt`, the window ending at the last sample; the power term is
//!
//!   ```text
//!   P = (1 / T_w) integral_window C_S(t) 2 A k (-cos 2kt) dt
//!   ```
//!
//!   and `PF = mean(C_L)^1.5 / (mean(C_D) + P)`. For `A = 0` or `k = 0` the power term is
//!   zero and the window has a fixed length. Integrals are trapezoidal over the samples,
//!   with linear interpolation at window ends that fall between samples.

use crate::params::Motion;

/// The force of the fluid on the body, `-rho sum_l w_l f_l`, from component-major
/// Lagrangian forces `f` (length `3 N`) and volume weights `weights` (length `N`).
pub fn body_force(f: &[f64], weights: &[f64], rho: f64) -> [f64; 3] {
    let n = weights.len();
    assert_eq!(f.len(), 3 * n, "body_force: force length");
    let mut out = [0.0; 3];
    for (c, o) in out.iter_mut().enumerate() {
        *o = -rho
            * f[c * n..(c + 1) * n]
                .iter()
                .zip(weights)
                .map(|(a, w)| a * w)
                .sum::<f64>();
    }
    out
}

/// Reference quantities of the coefficients.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    pub rho: f64,
    pub speed: f64,
    pub area: f64,
}

impl Default for Reference {
    /// `rho = 1`, `U = 1`, `S = 2` (the AR = 2 plate of unit chord).
    fn default() -> Self {
        Reference {
            rho: 1.0,
            speed: 1.0,
            area: 2.0,
        }
    }
}

/// `[C_D, C_L, C_S] = F / (0.5 rho U^2 S)`.
pub fn coefficients(force: [f64; 3], r: &Reference) -> [f64; 3] {
    let q = 0.5 * r.rho * r.speed * r.speed * r.area;
    force.map(|v| v / q)
}

/// How to average.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Averaging {
    /// Samples before this time are the start-up transient.
    pub t_skip: f64,
    /// Number of whole periods to average over (the last ones); `None`: as many as fit
    /// after `t_skip`.
    pub n_periods: Option<usize>,
    /// Window length for a stationary plate; `<= 0`: from `t_skip` to the end.
    pub fixed_window: f64,
}

impl Default for Averaging {
    fn default() -> Self {
        Averaging {
            t_skip: 0.0,
            n_periods: None,
            fixed_window: 0.0,
        }
    }
}

/// Typed errors of the post-processing.
#[derive(Clone, Debug, PartialEq)]
pub enum ForceError {
    /// The histories have different lengths.
    LengthMismatch { t: usize, other: usize },
    /// Times are not strictly increasing at `index`.
    NotIncreasing { index: usize },
    /// A non-finite sample at `index`.
    NonFinite { index: usize },
    /// Not enough data after `t_skip` for the window asked for.
    TooShort { needed: f64, available: f64 },
    /// A parameter is out of range.
    InvalidParameter { name: &'static str, value: f64 },
}

impl std::fmt::Display for ForceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ForceError::LengthMismatch { t, other } => {
                write!(f, "force history lengths differ: {t} times, {other} values")
            }
            ForceError::NotIncreasing { index } => {
                write!(f, "times not increasing at sample {index}")
            }
            ForceError::NonFinite { index } => write!(f, "non-finite force at sample {index}"),
            ForceError::TooShort { needed, available } => write!(
                f,
                "averaging needs {needed} time units after the transient, the run has {available}"
            ),
            ForceError::InvalidParameter { name, value } => write!(f, "invalid {name} = {value}"),
        }
    }
}

impl std::error::Error for ForceError {}

/// The power factor, or why it is undefined.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PowerFactor {
    /// `mean(C_L)^1.5 / (mean(C_D) + P)`.
    Value(f64),
    /// `mean(C_L) < 0`: the 1.5 power is undefined.
    NegativeLift { cl: f64 },
    /// `mean(C_D) + P <= 0`.
    NonPositiveDenominator { denominator: f64 },
}

impl PowerFactor {
    pub fn new(cl: f64, cd: f64, power: f64) -> PowerFactor {
        let den = cd + power;
        if cl < 0.0 {
            PowerFactor::NegativeLift { cl }
        } else if den <= 0.0 {
            PowerFactor::NonPositiveDenominator { denominator: den }
        } else {
            PowerFactor::Value(cl.powf(1.5) / den)
        }
    }
    /// The value when defined.
    pub fn value(&self) -> Option<f64> {
        match *self {
            PowerFactor::Value(v) => Some(v),
            _ => None,
        }
    }
}

/// Means over one sub-window (a period, or half the fixed window of a stationary plate).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowMeans {
    pub t0: f64,
    pub t1: f64,
    pub cd: f64,
    pub cl: f64,
    pub cs: f64,
    /// The power term over this sub-window.
    pub power: f64,
}

impl WindowMeans {
    pub fn pf(&self) -> PowerFactor {
        PowerFactor::new(self.cl, self.cd, self.power)
    }
}

/// Relative change between the last two sub-windows, `|x_last - x_prev| / |x_last|`
/// (`None` with fewer than two sub-windows or a zero reference).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PeriodChange {
    pub cd: Option<f64>,
    pub cl: Option<f64>,
    /// Of the denominator `mean(C_D) + P`.
    pub denominator: Option<f64>,
    pub pf: Option<f64>,
}

impl PeriodChange {
    /// The largest of the available changes (C_D, C_L, denominator, PF).
    pub fn max(&self) -> Option<f64> {
        [self.cd, self.cl, self.denominator, self.pf]
            .into_iter()
            .flatten()
            .reduce(f64::max)
    }
}

/// Period-averaged coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct ForceSummary {
    /// Averaging window `[t0, t1]`.
    pub t0: f64,
    pub t1: f64,
    /// The period `pi / k`, `None` for a stationary plate.
    pub period: Option<f64>,
    /// Whole periods averaged over (0 for a stationary plate).
    pub n_periods: usize,
    pub cd: f64,
    pub cl: f64,
    pub cs: f64,
    /// Power term `P`.
    pub power: f64,
    pub pf: PowerFactor,
    /// Per-period means (stationary plate: the two halves of the window).
    pub periods: Vec<WindowMeans>,
    /// Change between the last two entries of `periods`.
    pub change: PeriodChange,
}

/// Trapezoidal integral over `[a, b]` (inside `[t_0, t_last]`) of the piecewise-linear
/// interpolant of the samples `g(i)` at times `t`.
pub fn integrate(t: &[f64], g: impl Fn(usize) -> f64, a: f64, b: f64) -> f64 {
    if t.len() < 2 || b <= a {
        return 0.0;
    }
    let lerp = |i: usize, x: f64| {
        let s = (x - t[i]) / (t[i + 1] - t[i]);
        g(i) + s * (g(i + 1) - g(i))
    };
    // First segment ending after a.
    let mut i = t
        .partition_point(|&x| x <= a)
        .saturating_sub(1)
        .min(t.len() - 2);
    let mut sum = 0.0;
    while i + 1 < t.len() && t[i] < b {
        let lo = a.max(t[i]);
        let hi = b.min(t[i + 1]);
        if hi > lo {
            sum += 0.5 * (hi - lo) * (lerp(i, lo) + lerp(i, hi));
        }
        i += 1;
    }
    sum
}

fn window_means(
    t: &[f64],
    cd: &[f64],
    cl: &[f64],
    cs: &[f64],
    m: &Motion,
    t0: f64,
    t1: f64,
) -> WindowMeans {
    let len = t1 - t0;
    let mean = |y: &[f64]| integrate(t, |i| y[i], t0, t1) / len;
    let power = if m.period().is_some() {
        integrate(t, |i| cs[i] * m.power_weight(t[i]), t0, t1) / len
    } else {
        0.0
    };
    WindowMeans {
        t0,
        t1,
        cd: mean(cd),
        cl: mean(cl),
        cs: mean(cs),
        power,
    }
}

fn rel_change(last: f64, prev: f64) -> Option<f64> {
    if last != 0.0 && last.is_finite() && prev.is_finite() {
        Some((last - prev).abs() / last.abs())
    } else {
        None
    }
}

/// Averages force-coefficient histories (`t` strictly increasing, same lengths) over whole
/// periods after the transient, and computes the power term and the power factor.
pub fn summarize(
    t: &[f64],
    cd: &[f64],
    cl: &[f64],
    cs: &[f64],
    motion: &Motion,
    avg: &Averaging,
) -> Result<ForceSummary, ForceError> {
    for y in [cd, cl, cs] {
        if y.len() != t.len() {
            return Err(ForceError::LengthMismatch {
                t: t.len(),
                other: y.len(),
            });
        }
    }
    for (name, v) in [
        ("amplitude", motion.amplitude),
        ("k", motion.k),
        ("t_skip", avg.t_skip),
    ] {
        if !v.is_finite() || (name != "t_skip" && v < 0.0) {
            return Err(ForceError::InvalidParameter { name, value: v });
        }
    }
    if !avg.fixed_window.is_finite() {
        return Err(ForceError::InvalidParameter {
            name: "fixed_window",
            value: avg.fixed_window,
        });
    }
    for i in 0..t.len() {
        if ![t[i], cd[i], cl[i], cs[i]].iter().all(|v| v.is_finite()) {
            return Err(ForceError::NonFinite { index: i });
        }
        if i > 0 && t[i] <= t[i - 1] {
            return Err(ForceError::NotIncreasing { index: i });
        }
    }
    if t.len() < 2 {
        return Err(ForceError::TooShort {
            needed: f64::NAN,
            available: 0.0,
        });
    }
    let t_end = t[t.len() - 1];
    let start = avg.t_skip.max(t[0]);
    let available = t_end - start;
    let period = motion.period();
    let (t0, n_periods, bounds): (f64, usize, Vec<(f64, f64)>) = match period {
        Some(p) => {
            let eps = 1e-9 * p;
            let fit = ((available + eps) / p).floor().max(0.0) as usize;
            let n = avg.n_periods.unwrap_or(fit);
            if n == 0 || n > fit {
                return Err(ForceError::TooShort {
                    needed: p * n.max(1) as f64,
                    available,
                });
            }
            let t0 = t_end - n as f64 * p;
            let b = (0..n)
                .map(|m| (t0 + m as f64 * p, t0 + (m + 1) as f64 * p))
                .collect();
            (t0, n, b)
        }
        None => {
            let len = if avg.fixed_window > 0.0 {
                avg.fixed_window
            } else {
                available
            };
            if len > available * (1.0 + 1e-12) || len <= 0.0 {
                return Err(ForceError::TooShort {
                    needed: len,
                    available,
                });
            }
            let t0 = t_end - len;
            let mid = t0 + 0.5 * len;
            (t0, 0, vec![(t0, mid), (mid, t_end)])
        }
    };
    Ok(finish(
        t, cd, cl, cs, motion, period, t0, t_end, n_periods, &bounds,
    ))
}

/// Means over `[t0, t_end]` and its sub-windows `bounds`, and the change between the
/// last two sub-windows.
#[allow(clippy::too_many_arguments)]
fn finish(
    t: &[f64],
    cd: &[f64],
    cl: &[f64],
    cs: &[f64],
    motion: &Motion,
    period: Option<f64>,
    t0: f64,
    t_end: f64,
    n_periods: usize,
    bounds: &[(f64, f64)],
) -> ForceSummary {
    let all = window_means(t, cd, cl, cs, motion, t0, t_end);
    let periods: Vec<WindowMeans> = bounds
        .iter()
        .map(|&(a, b)| window_means(t, cd, cl, cs, motion, a, b))
        .collect();
    let change = if periods.len() >= 2 {
        let (last, prev) = (&periods[periods.len() - 1], &periods[periods.len() - 2]);
        PeriodChange {
            cd: rel_change(last.cd, prev.cd),
            cl: rel_change(last.cl, prev.cl),
            denominator: rel_change(last.cd + last.power, prev.cd + prev.power),
            pf: match (last.pf().value(), prev.pf().value()) {
                (Some(a), Some(b)) => rel_change(a, b),
                _ => None,
            },
        }
    } else {
        PeriodChange::default()
    };
    ForceSummary {
        t0,
        t1: t_end,
        period,
        n_periods,
        cd: all.cd,
        cl: all.cl,
        cs: all.cs,
        power: all.power,
        pf: PowerFactor::new(all.cl, all.cd, all.power),
        periods,
        change,
    }
}

/// Like [`summarize`], but over the fixed window `[t_end - len, t_end]` whatever the
/// motion (`len <= 0`: everything after `t_skip`); the power term is still the mean of
/// `C_S (-2 A k cos 2kt)` over the window, which is the period mean only when the window
/// holds whole periods. For runs too short for, or periods too long for, whole periods.
pub fn summarize_window(
    t: &[f64],
    cd: &[f64],
    cl: &[f64],
    cs: &[f64],
    motion: &Motion,
    t_skip: f64,
    len: f64,
) -> Result<ForceSummary, ForceError> {
    let stationary = Motion::default();
    let avg = Averaging {
        t_skip,
        n_periods: None,
        fixed_window: len,
    };
    let s = summarize(t, cd, cl, cs, &stationary, &avg)?;
    let bounds: Vec<(f64, f64)> = s.periods.iter().map(|w| (w.t0, w.t1)).collect();
    Ok(finish(
        t,
        cd,
        cl,
        cs,
        motion,
        motion.period(),
        s.t0,
        s.t1,
        0,
        &bounds,
    ))
}

/// Force history of a run: the force of the fluid on the body after every step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ForceRecord {
    /// Times at the end of the steps.
    pub t: Vec<f64>,
    /// `F = -rho sum_l w_l f_l` at those times (`rho = 1`).
    pub force: Vec<[f64; 3]>,
}

impl ForceRecord {
    /// Appends one sample.
    pub fn push(&mut self, t: f64, force: [f64; 3]) {
        self.t.push(t);
        self.force.push(force);
    }
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// True if empty.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// `[C_D, C_L, C_S]` histories.
    pub fn coefficients(&self, r: &Reference) -> [Vec<f64>; 3] {
        let c: Vec<[f64; 3]> = self.force.iter().map(|&f| coefficients(f, r)).collect();
        std::array::from_fn(|k| c.iter().map(|v| v[k]).collect())
    }
}
