//! Force coefficients and their period averages against analytic integrals.

use spanbo_core::forces::{
    body_force, coefficients, integrate, summarize, Averaging, ForceError, PowerFactor, Reference,
};
use spanbo_core::params::Motion;
use std::f64::consts::PI;

/// Samples `t = 0, dt, ..` up to `t_end` and evaluates the three histories.
fn history(
    dt: f64,
    t_end: f64,
    cd: impl Fn(f64) -> f64,
    cl: impl Fn(f64) -> f64,
    cs: impl Fn(f64) -> f64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = (t_end / dt).round() as usize;
    let t: Vec<f64> = (0..=n).map(|i| i as f64 * dt).collect();
    let a = t.iter().map(|&x| cd(x)).collect();
    let b = t.iter().map(|&x| cl(x)).collect();
    let c = t.iter().map(|&x| cs(x)).collect();
    (t, a, b, c)
}

#[test]
fn body_force_and_coefficients_by_hand() {
    // Two points, weights 0.5 and 1.5; f component-major.
    let w = [0.5, 1.5];
    let f = [1.0, 2.0, -1.0, 0.0, 4.0, -2.0];
    let force = body_force(&f, &w, 1.0);
    assert_eq!(force, [-(0.5 + 3.0), -(-0.5), -(2.0 - 3.0)]);
    let c = coefficients([1.0, 2.0, -0.5], &Reference::default());
    assert_eq!(c, [1.0, 2.0, -0.5]); // 0.5 rho U^2 S = 1 for S = 2
    let c = coefficients(
        [1.0, 0.0, 0.0],
        &Reference {
            rho: 2.0,
            speed: 0.5,
            area: 2.0,
        },
    );
    assert!((c[0] - 2.0).abs() < 1e-15);
}

#[test]
fn trapezoid_is_exact_for_linear_data_on_any_window() {
    let t = [0.0, 0.3, 0.35, 1.0, 1.7, 2.0];
    let g = |x: f64| 2.0 - 3.0 * x;
    for (a, b) in [(0.0, 2.0), (0.1, 1.9), (0.31, 0.34), (0.4, 0.6), (1.0, 1.7)] {
        let got = integrate(&t, |i| g(t[i]), a, b);
        let want = 2.0 * (b - a) - 1.5 * (b * b - a * a);
        assert!((got - want).abs() < 1e-14, "[{a}, {b}]: {got} vs {want}");
    }
}

#[test]
fn power_term_of_a_cosine_spanwise_force_is_minus_a_k_amplitude() {
    // C_S = a cos 2kt gives P = (1/T) int a cos(2kt) 2Ak (-cos 2kt) dt = -A k a over whole
    // periods; a lift oscillation averages out only over whole periods.
    let (amp, k, a) = (0.8, 0.49, 0.3);
    let period = PI / k;
    let dt = 0.005;
    let (t, cd, cl, cs) = history(
        dt,
        40.0,
        |_| 1.1,
        |x| 0.7 + 0.2 * (2.0 * k * x + 0.4).sin(),
        |x| a * (2.0 * k * x).cos(),
    );
    let m = Motion::new(amp, k);
    let s = summarize(
        &t,
        &cd,
        &cl,
        &cs,
        &m,
        &Averaging {
            t_skip: 5.0,
            ..Default::default()
        },
    )
    .unwrap();
    // As many whole periods as fit in [5, 40]: floor(35 / T) = 5.
    assert_eq!(s.n_periods, 5);
    assert_eq!(s.period, Some(period));
    assert!((s.t1 - 40.0).abs() < 1e-12 && (s.t0 - (40.0 - 5.0 * period)).abs() < 1e-12);
    assert!(s.t0 >= 5.0);
    let p_exact = -amp * k * a;
    // Trapezoid error O(dt^2 (2k)^2 / 12) relative.
    assert!(
        (s.power - p_exact).abs() < 1e-5,
        "P = {} vs {}",
        s.power,
        p_exact
    );
    assert!((s.cd - 1.1).abs() < 1e-12);
    assert!(
        (s.cl - 0.7).abs() < 1e-6,
        "C_L mean {} over whole periods",
        s.cl
    );
    assert!(s.cs.abs() < 1e-6);
    let pf = 0.7f64.powf(1.5) / (1.1 + p_exact);
    assert!((s.pf.value().unwrap() - pf).abs() < 1e-5);
    assert_eq!(s.periods.len(), 5);
    for w in &s.periods {
        assert!((w.t1 - w.t0 - period).abs() < 1e-12);
        assert!((w.power - p_exact).abs() < 1e-5);
    }
    // A periodic signal: period-to-period changes at quadrature level.
    assert!(s.change.max().unwrap() < 1e-5, "{:?}", s.change);

    // The last two periods only.
    let s2 = summarize(
        &t,
        &cd,
        &cl,
        &cs,
        &m,
        &Averaging {
            t_skip: 5.0,
            n_periods: Some(2),
            fixed_window: 0.0,
        },
    )
    .unwrap();
    assert_eq!(s2.n_periods, 2);
    assert!((s2.t0 - (40.0 - 2.0 * period)).abs() < 1e-12);
    assert!((s2.power - p_exact).abs() < 1e-5);

    // A window that is not whole periods would not average the lift out: check that the
    // selection matters by averaging over 5.5 periods by hand.
    let t0 = 40.0 - 5.5 * period;
    let partial = integrate(&t, |i| cl[i], t0, 40.0) / (40.0 - t0);
    assert!((partial - 0.7).abs() > 1e-3);
}

#[test]
fn too_few_periods_is_an_error() {
    let k = 0.2; // T = 15.7
    let (t, cd, cl, cs) = history(0.01, 20.0, |_| 1.0, |_| 0.5, |_| 0.0);
    let m = Motion::new(1.0, k);
    let e = summarize(
        &t,
        &cd,
        &cl,
        &cs,
        &m,
        &Averaging {
            t_skip: 5.0,
            ..Default::default()
        },
    );
    assert!(matches!(e, Err(ForceError::TooShort { .. })), "{e:?}");
    let e = summarize(
        &t,
        &cd,
        &cl,
        &cs,
        &m,
        &Averaging {
            t_skip: 0.0,
            n_periods: Some(2),
            fixed_window: 0.0,
        },
    );
    assert!(matches!(e, Err(ForceError::TooShort { .. })));
    let ok = summarize(
        &t,
        &cd,
        &cl,
        &cs,
        &m,
        &Averaging {
            t_skip: 0.0,
            n_periods: Some(1),
            fixed_window: 0.0,
        },
    );
    assert_eq!(ok.unwrap().n_periods, 1);
}

#[test]
fn stationary_plate_uses_a_fixed_window_and_no_power() {
    let (t, cd, cl, cs) = history(0.01, 20.0, |x| 0.7 + 0.01 * x, |_| 0.6, |x| 0.1 * x.sin());
    for m in [Motion::new(0.0, 0.5), Motion::new(1.0, 0.0)] {
        let avg = Averaging {
            t_skip: 10.0,
            n_periods: None,
            fixed_window: 5.0,
        };
        let s = summarize(&t, &cd, &cl, &cs, &m, &avg).unwrap();
        assert_eq!((s.period, s.n_periods, s.power), (None, 0, 0.0));
        assert!((s.t0 - 15.0).abs() < 1e-12);
        // Mean of 0.7 + 0.01 t over [15, 20] is 0.7 + 0.175; trapezoid exact for linear data.
        assert!((s.cd - 0.875).abs() < 1e-13);
        assert!((s.pf.value().unwrap() - 0.6f64.powf(1.5) / 0.875).abs() < 1e-13);
        // Halves [15, 17.5] and [17.5, 20]: means 0.8625 and 0.8875.
        assert_eq!(s.periods.len(), 2);
        assert!((s.change.cd.unwrap() - 0.025 / 0.8875).abs() < 1e-12);
        assert!(s.change.cl.unwrap() < 1e-15);
        // fixed_window <= 0: from t_skip to the end.
        let s = summarize(
            &t,
            &cd,
            &cl,
            &cs,
            &m,
            &Averaging {
                t_skip: 10.0,
                ..Default::default()
            },
        )
        .unwrap();
        assert!((s.t0 - 10.0).abs() < 1e-12 && (s.cd - 0.85).abs() < 1e-13);
        // A window longer than the data after the transient.
        let e = summarize(
            &t,
            &cd,
            &cl,
            &cs,
            &m,
            &Averaging {
                t_skip: 10.0,
                n_periods: None,
                fixed_window: 12.0,
            },
        );
        assert!(matches!(e, Err(ForceError::TooShort { .. })));
    }
}

#[test]
fn period_change_of_a_drifting_lift() {
    // C_L = 0.7 + 0.01 t: period means 0.7 + 0.01 t_mid, exactly (linear data).
    let k = 0.5;
    let period = PI / k;
    let (t, cd, cl, cs) = history(0.01, 30.0, |_| 1.0, |x| 0.7 + 0.01 * x, |_| 0.0);
    let s = summarize(
        &t,
        &cd,
        &cl,
        &cs,
        &Motion::new(0.5, k),
        &Averaging::default(),
    )
    .unwrap();
    assert_eq!(s.n_periods, 4);
    let last = 0.7 + 0.01 * (30.0 - 0.5 * period);
    let prev = 0.7 + 0.01 * (30.0 - 1.5 * period);
    assert!((s.change.cl.unwrap() - (last - prev) / last).abs() < 1e-12);
    assert!(s.change.cd.unwrap() < 1e-15);
    assert!((s.periods[3].cl - last).abs() < 1e-12);
}

#[test]
fn undefined_power_factor_is_typed() {
    let k = 0.5;
    let m = Motion::new(1.0, k);
    // Negative lift.
    let (t, cd, cl, cs) = history(0.01, 20.0, |_| 1.0, |_| -0.2, |_| 0.0);
    let s = summarize(&t, &cd, &cl, &cs, &m, &Averaging::default()).unwrap();
    assert_eq!(s.pf, PowerFactor::NegativeLift { cl: s.cl });
    assert!(s.pf.value().is_none());
    // Power term -A k a = -0.5 * 0.5 = -0.25 below a drag of 0.1: denominator <= 0.
    let (t, cd, cl, cs) = history(0.002, 20.0, |_| 0.1, |_| 0.5, |x| 0.5 * (2.0 * k * x).cos());
    let s = summarize(&t, &cd, &cl, &cs, &m, &Averaging::default()).unwrap();
    match s.pf {
        PowerFactor::NonPositiveDenominator { denominator } => {
            assert!((denominator + 0.15).abs() < 1e-5)
        }
        other => panic!("expected a non-positive denominator, got {other:?}"),
    }
    assert_eq!(PowerFactor::new(0.0, 1.0, 0.0), PowerFactor::Value(0.0));
}

#[test]
fn malformed_histories_are_errors() {
    let m = Motion::new(1.0, 0.5);
    let avg = Averaging::default();
    let t = [0.0, 1.0, 1.0];
    let y = [0.0; 3];
    assert!(matches!(
        summarize(&t, &y, &y, &y, &m, &avg),
        Err(ForceError::NotIncreasing { index: 2 })
    ));
    let t = [0.0, 1.0, 2.0];
    let bad = [0.0, f64::NAN, 0.0];
    assert!(matches!(
        summarize(&t, &y, &bad, &y, &m, &avg),
        Err(ForceError::NonFinite { index: 1 })
    ));
    assert!(matches!(
        summarize(&t, &y[..2], &y, &y, &m, &avg),
        Err(ForceError::LengthMismatch { .. })
    ));
    let neg = Motion::new(-1.0, 0.5);
    assert!(matches!(
        summarize(&t, &y, &y, &y, &neg, &avg),
        Err(ForceError::InvalidParameter { .. })
    ));
}
