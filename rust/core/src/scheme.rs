//! Time schemes as coefficient tables.
//!
//! Every scheme is a sequence of implicit-explicit stages. With `L = -nu Delta_2` the
//! viscous operator and `N` the explicit terms (convection, fringe, body force), a
//! stage advances the fluxes `q -> q'` by
//!
//! `(q' - q) / dt = gamma N(q) + zeta N_prev - nu alpha Delta_2 q - nu beta Delta_2 q'`
//!
//! where `N_prev` is the explicit term of the previous evaluation (the previous
//! stage, or for single-stage multistep schemes the previous step). Consistency
//! needs `alpha + beta = gamma + zeta` per stage and the gammas plus zetas summing
//! to one. Stage `k` starts at `t + c_k dt`, `c_k = sum_{j<k} (gamma_j + zeta_j)`.
//! The implicit operator of a stage is `K = *1 Delta_1 (1/dt + nu beta Delta_1)`.

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

/// One stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage {
    pub gamma: f64,
    pub zeta: f64,
    pub alpha: f64,
    pub beta: f64,
}

/// Which scheme (for parameters and configs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SchemeKind {
    /// Adams-Bashforth 2 for the explicit terms, Crank-Nicolson for viscosity.
    Ab2Cn,
    /// The low-storage RK3 / Crank-Nicolson scheme of Spalart, Moser and Rogers (1991).
    Rk3Cn,
}

/// A scheme: its stages, and the stages of a start-up step (first step of a
/// multistep scheme, when no `N_prev` exists).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scheme {
    pub kind: SchemeKind,
    pub name: &'static str,
    pub stages: &'static [Stage],
    pub startup: &'static [Stage],
}

const AB2CN: [Stage; 1] = [Stage {
    gamma: 1.5,
    zeta: -0.5,
    alpha: 0.5,
    beta: 0.5,
}];
/// Forward Euler / Crank-Nicolson: one local O(dt^2) error, so the global order stays 2.
const EULERCN: [Stage; 1] = [Stage {
    gamma: 1.0,
    zeta: 0.0,
    alpha: 0.5,
    beta: 0.5,
}];
const RK3CN: [Stage; 3] = [
    Stage {
        gamma: 8.0 / 15.0,
        zeta: 0.0,
        alpha: 4.0 / 15.0,
        beta: 4.0 / 15.0,
    },
    Stage {
        gamma: 5.0 / 12.0,
        zeta: -17.0 / 60.0,
        alpha: 1.0 / 15.0,
        beta: 1.0 / 15.0,
    },
    Stage {
        gamma: 3.0 / 4.0,
        zeta: -5.0 / 12.0,
        alpha: 1.0 / 6.0,
        beta: 1.0 / 6.0,
    },
];

impl Scheme {
    pub fn new(kind: SchemeKind) -> Scheme {
        match kind {
            SchemeKind::Ab2Cn => Scheme {
                kind,
                name: "AB2/CN",
                stages: &AB2CN,
                startup: &EULERCN,
            },
            SchemeKind::Rk3Cn => Scheme {
                kind,
                name: "RK3/CN (SMR91)",
                stages: &RK3CN,
                startup: &RK3CN,
            },
        }
    }

    /// Every scheme, for tests that loop over them.
    pub fn all() -> [Scheme; 2] {
        [
            Scheme::new(SchemeKind::Ab2Cn),
            Scheme::new(SchemeKind::Rk3Cn),
        ]
    }

    /// The stages of the next step: the start-up stages if there is no history yet.
    pub fn stages_for(&self, has_history: bool) -> &'static [Stage] {
        if has_history {
            self.stages
        } else {
            self.startup
        }
    }

    /// Start time offsets `c_k` (fractions of dt) of the given stages, and 1 at the end.
    pub fn stage_times(stages: &[Stage], k: usize) -> f64 {
        stages[..k].iter().map(|s| s.gamma + s.zeta).sum()
    }

    /// The distinct implicit coefficients `beta` used by this scheme (start-up included).
    pub fn betas(&self) -> Vec<f64> {
        let mut v: Vec<f64> = Vec::new();
        for s in self.stages.iter().chain(self.startup) {
            if !v.iter().any(|b| (b - s.beta).abs() < 1e-15) {
                v.push(s.beta);
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_are_consistent() {
        for s in Scheme::all() {
            for st in [s.stages, s.startup] {
                let total: f64 = st.iter().map(|x| x.gamma + x.zeta).sum();
                assert!((total - 1.0).abs() < 1e-14, "{}", s.name);
                for x in st {
                    assert!(
                        (x.alpha + x.beta - x.gamma - x.zeta).abs() < 1e-14,
                        "{}",
                        s.name
                    );
                }
            }
        }
    }
}
