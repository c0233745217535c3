//! Analytic checks of the cosmology (expansion, growth, spherical collapse) and of the linear
//! power-spectrum statistics, against closed forms and independently coded integrations.

use ttt_core::cosmology::{Cosmology, DELTA_COLLAPSE_EDS, DELTA_TURNAROUND_EDS};
use ttt_core::numerics::{OdeOptions, integrate_ode};
use ttt_core::spectrum::{PowerSpectrum, Transfer, j_n_kernel, j_n_of, sinc, tophat_window};
use ttt_core::units::HUBBLE_TIME_GYR_H;

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

fn lcdm() -> Cosmology {
    Cosmology::new(0.3, 0.7, 0.7).unwrap()
}

// ---------------------------------------------------------------------------------------------
// Validation
// ---------------------------------------------------------------------------------------------

#[test]
fn new_validates_parameters() {
    assert!(Cosmology::new(0.3, 0.7, 0.7).is_ok());
    assert!(Cosmology::new(1.0, 0.0, 0.5).is_ok());
    assert!(Cosmology::new(0.3, 0.0, 0.7).is_ok()); // open
    assert!(Cosmology::new(2.0, 0.0, 0.7).is_ok()); // closed, recollapses at a = 2
    assert!(Cosmology::new(0.3, -0.2, 0.7).is_ok()); // negative Λ, recollapses later
    assert!(Cosmology::new(0.0, 0.7, 0.7).is_err());
    assert!(Cosmology::new(-0.1, 0.7, 0.7).is_err());
    assert!(Cosmology::new(0.3, 0.7, 0.0).is_err());
    assert!(Cosmology::new(f64::NAN, 0.7, 0.7).is_err());
    assert!(Cosmology::new(0.3, f64::INFINITY, 0.7).is_err());
    // Ω_m = 0.1, Ω_Λ = 2: E² < 0 near a = 0.43, a bouncing model.
    assert!(Cosmology::new(0.1, 2.0, 0.7).is_err());
    // Closed Ω_m = 0.3 with Ω_Λ = 1.70 still expands monotonically (min g ≈ 0.005 at a ≈ 0.44);
    // Ω_Λ = 1.75 bounces there.
    assert!(Cosmology::new(0.3, 1.70, 0.7).is_ok());
    assert!(Cosmology::new(0.3, 1.75, 0.7).is_err());
}

#[test]
fn out_of_domain_arguments_do_not_panic() {
    for c in [
        lcdm(),
        Cosmology::einstein_de_sitter(0.7),
        Cosmology::new(2.0, 0.0, 0.7).unwrap(),
    ] {
        assert!(c.time_gyr(-1.0).is_nan());
        assert!(c.growth(f64::NAN).is_nan());
        assert!(c.scale_factor_at_gyr(-1.0).is_nan());
        assert!(c.scale_factor_at_growth(-0.5).is_nan());
        assert_eq!(c.time_gyr(0.0), 0.0);
        assert_eq!(c.growth(0.0), 0.0);
        assert_eq!(c.scale_factor_at_gyr(0.0), 0.0);
        assert!(c.delta_turnaround(0.0).is_nan());
        assert_eq!(c.turnaround_scale_factor(0.0), None);
        assert_eq!(c.turnaround_scale_factor(-1.0), None);
        assert_eq!(c.turnaround_scale_factor(f64::NAN), None);
    }
    // Past maximum expansion of a closed model (a_max = 2).
    let closed = Cosmology::new(2.0, 0.0, 0.7).unwrap();
    assert!(closed.time_gyr(2.5).is_nan());
    assert!(closed.growth(2.5).is_nan());
    assert!(closed.scale_factor_at_gyr(1e3).is_nan());
}

// ---------------------------------------------------------------------------------------------
// Einstein–de Sitter
// ---------------------------------------------------------------------------------------------

#[test]
fn eds_age_is_two_thirds_hubble_time() {
    let c = Cosmology::einstein_de_sitter(0.5);
    // 2/(3 H0) with 1/H0 = 9.7779 Gyr/h, h = 0.5.
    assert!(
        (c.t0_gyr() - 13.037_229_622).abs() < 1e-3,
        "t0 = {}",
        c.t0_gyr()
    );
    assert!(rel(c.t0_gyr(), 2.0 / 3.0 * HUBBLE_TIME_GYR_H / 0.5) < 1e-14);
    for a in [1e-4, 0.02, 0.5, 1.0, 3.0] {
        assert!(rel(c.time_over_t0(a), a.powf(1.5)) < 1e-14);
        assert!(rel(c.scale_factor_at_gyr(c.time_gyr(a)), a) < 1e-14);
        assert!(rel(c.scale_factor_at_t_over_t0(a.powf(1.5)), a) < 1e-14);
    }
}

#[test]
fn eds_growth_is_a_and_rate_is_one() {
    let c = Cosmology::einstein_de_sitter(0.7);
    for a in [1e-3, 0.1, 0.5, 1.0, 2.0] {
        assert!(rel(c.growth(a), a) < 1e-15);
        assert!((c.growth_rate(a) - 1.0).abs() < 1e-15);
        assert!(rel(c.scale_factor_at_growth(a), a) < 1e-15);
        assert!(rel(c.hubble(a), 100.0 * a.powf(-1.5)) < 1e-14);
    }
}

#[test]
fn eds_ttt_growth_is_proportional_to_time() {
    let c = Cosmology::einstein_de_sitter(0.7);
    let ratio1 = c.ttt_growth(1.0) / c.time_gyr(1.0);
    for i in 0..=100 {
        let a = 0.01 + 0.99 * i as f64 / 100.0;
        assert!(
            rel(c.ttt_growth(a) / c.time_gyr(a), ratio1) < 1e-10,
            "a = {a}"
        );
    }
    // a²Ḋ = a² (dD/da) (da/dt) = H0 a^{3/2}: 100 km/s per Mpc/h today.
    assert!(rel(c.ttt_growth(1.0), 100.0) < 1e-14);
}

#[test]
fn nearly_eds_general_route_matches_closed_forms() {
    // Ω_m = 1 − 1e-10 (open by 1e-10) goes through the quadratures and root finders; every
    // quantity differs from Einstein–de Sitter only at O(1e-10).
    let c = Cosmology::new(1.0 - 1e-10, 0.0, 0.5).unwrap();
    let eds = Cosmology::einstein_de_sitter(0.5);
    assert!(!c.is_einstein_de_sitter());
    assert!(rel(c.t0_gyr(), eds.t0_gyr()) < 1e-9);
    for a in [1e-3, 0.1, 0.7, 1.0, 4.0] {
        assert!(rel(c.time_gyr(a), eds.time_gyr(a)) < 1e-9, "t({a})");
        assert!(rel(c.growth(a), a) < 1e-9, "D({a}) = {}", c.growth(a));
        assert!((c.growth_rate(a) - 1.0).abs() < 1e-9, "f({a})");
        assert!(rel(c.ttt_growth(a), eds.ttt_growth(a)) < 1e-9);
        assert!(rel(c.scale_factor_at_growth(a), a) < 1e-9);
        assert!(rel(c.scale_factor_at_gyr(eds.time_gyr(a)), a) < 1e-9);
    }
    for a in [0.02, 0.5, 1.0, 2.0] {
        assert!(
            rel(c.delta_turnaround(a), DELTA_TURNAROUND_EDS) < 1e-5,
            "δ_ta({a})"
        );
        assert!(
            rel(c.delta_collapse(a), DELTA_COLLAPSE_EDS) < 1e-5,
            "δ_c({a})"
        );
    }
    for d0 in [0.3, 1.0, 3.0] {
        let a_ta = c.turnaround_scale_factor(d0).unwrap();
        assert!(rel(a_ta, DELTA_TURNAROUND_EDS / d0) < 1e-8, "a_ta({d0})");
    }
}

// ---------------------------------------------------------------------------------------------
// Flat ΛCDM and open models
// ---------------------------------------------------------------------------------------------

/// D(a)/D(1) by integrating D'' + (3/a + E'/E) D' − (3/2) Ω_m/(a⁵E²) D = 0 with fixed-step
/// RK4 in s = ln a (so y = (D, dD/da), dy/ds = a dy/da), from the growing mode D = a at
/// a = 1e-5 where Λ and curvature are negligible.
fn growth_by_ode(om: f64, ol: f64, a_out: &[f64]) -> Vec<f64> {
    let ok = 1.0 - om - ol;
    let e2 = |a: f64| om / a.powi(3) + ok / a.powi(2) + ol;
    let dlne_da = |a: f64| (-3.0 * om / a.powi(4) - 2.0 * ok / a.powi(3)) / (2.0 * e2(a));
    let rhs = |s: f64, y: [f64; 2]| {
        let a = s.exp();
        let dd = y[1];
        let d2 = -(3.0 / a + dlne_da(a)) * dd + 1.5 * om / (a.powi(5) * e2(a)) * y[0];
        [a * dd, a * d2]
    };
    let (s0, steps_per_unit) = (1e-5f64.ln(), 4000.0);
    let mut targets: Vec<(usize, f64)> = a_out.iter().copied().enumerate().collect();
    targets.push((usize::MAX, 1.0));
    targets.sort_by(|x, y| x.1.total_cmp(&y.1));
    let (mut s, mut y) = (s0, [1e-5, 1.0]);
    let mut out = vec![0.0; a_out.len()];
    let mut d1 = 0.0;
    for (idx, a_t) in targets {
        let s_t = a_t.ln();
        let n = ((s_t - s) * steps_per_unit).ceil().max(1.0) as usize;
        let h = (s_t - s) / n as f64;
        for _ in 0..n {
            let k1 = rhs(s, y);
            let k2 = rhs(
                s + h / 2.0,
                [y[0] + h / 2.0 * k1[0], y[1] + h / 2.0 * k1[1]],
            );
            let k3 = rhs(
                s + h / 2.0,
                [y[0] + h / 2.0 * k2[0], y[1] + h / 2.0 * k2[1]],
            );
            let k4 = rhs(s + h, [y[0] + h * k3[0], y[1] + h * k3[1]]);
            for i in 0..2 {
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            s += h;
        }
        if idx == usize::MAX {
            d1 = y[0];
        } else {
            out[idx] = y[0];
        }
    }
    out.iter().map(|d| d / d1).collect()
}

#[test]
fn lcdm_growth_matches_direct_ode_integration() {
    let c = lcdm();
    let zs = [0.5, 1.0, 2.0, 5.0];
    let a_out: Vec<f64> = zs.iter().map(|z| 1.0 / (1.0 + z)).collect();
    let ode = growth_by_ode(0.3, 0.7, &a_out);
    for ((z, a), d) in zs.iter().zip(&a_out).zip(&ode) {
        assert!(
            rel(c.growth(*a), *d) < 1e-6,
            "z = {z}: {} vs ODE {d}",
            c.growth(*a)
        );
    }
    // The same for an open model with Λ.
    let c = Cosmology::new(0.3, 0.4, 0.7).unwrap();
    let ode = growth_by_ode(0.3, 0.4, &a_out);
    for (a, d) in a_out.iter().zip(&ode) {
        assert!(rel(c.growth(*a), *d) < 1e-6);
    }
    // Growth suppression of flat Ω_m = 0.3 today relative to D = a: 0.779
    // (e.g. Carroll, Press & Turner 1992).
    assert!((lcdm().growth_unnormalized(1.0) - 0.779).abs() < 1e-3);
}

#[test]
fn lcdm_age_matches_closed_form() {
    let c = lcdm();
    let (om, ol) = (0.3f64, 0.7f64);
    let t_h = HUBBLE_TIME_GYR_H / 0.7;
    let t_of_a = |a: f64| 2.0 / 3.0 * t_h / ol.sqrt() * ((ol / om).sqrt() * a.powf(1.5)).asinh();
    assert!(rel(c.t0_gyr(), t_of_a(1.0)) < 1e-10, "t0 = {}", c.t0_gyr());
    assert!((c.t0_gyr() - 13.47).abs() < 0.01);
    for a in [1e-6, 1e-3, 0.1, 0.5, 2.0, 10.0, 1e3] {
        assert!(rel(c.time_gyr(a), t_of_a(a)) < 1e-10, "t({a})");
        assert!(
            rel(c.scale_factor_at_gyr(t_of_a(a)), a) < 1e-10,
            "a(t({a}))"
        );
    }
    // t > t0 (a > 1) are reachable for ever.
    let a100 = c.scale_factor_at_gyr(100.0);
    assert!(rel(t_of_a(a100), 100.0) < 1e-10);
}

#[test]
fn lcdm_growth_rate_close_to_omega_m_power() {
    let c = lcdm();
    // Linder's (2005) f ≈ Ω_m(a)^0.55 is good to ~1% until Λ dominates.
    for a in [0.3, 0.6, 1.0] {
        let approx = c.omega_m_at(a).powf(0.55);
        assert!(
            rel(c.growth_rate(a), approx) < 0.01,
            "f({a}) = {} vs {approx}",
            c.growth_rate(a)
        );
    }
}

#[test]
fn growth_rate_consistent_with_growth_derivative_and_energy_identity() {
    for (om, ol) in [(0.3, 0.7), (0.3, 0.0), (0.25, 0.5), (1.5, 0.0), (0.3, -0.2)] {
        let c = Cosmology::new(om, ol, 0.7).unwrap();
        let ok = c.omega_k();
        for a in [0.05, 0.3, 1.0, 1.3] {
            // Centred difference of ln D in ln a.
            let hh = 1e-4f64;
            let fd = (c.growth(a * hh.exp()).ln() - c.growth(a * (-hh).exp()).ln()) / (2.0 * hh);
            assert!((c.growth_rate(a) - fd).abs() < 1e-7, "({om},{ol}) a = {a}");
            // The growing mode conserves the linearised shell energy:
            // Ω_m D̃/a + (2/3)Ω_k D̃ + (2/3) a² E² f D̃ = (5/3) Ω_m, D̃ → a early.
            let d = c.growth_unnormalized(a);
            let e2 = c.e_of_a(a).powi(2);
            let energy =
                om * d / a + 2.0 / 3.0 * ok * d + 2.0 / 3.0 * a * a * e2 * c.growth_rate(a) * d;
            assert!(
                rel(energy, 5.0 / 3.0 * om) < 1e-10,
                "({om},{ol}) a = {a}: {energy}"
            );
        }
    }
}

#[test]
fn open_model_age_and_growth_match_closed_forms() {
    let om = 0.3f64;
    let c = Cosmology::new(om, 0.0, 0.7).unwrap();
    let t_h = HUBBLE_TIME_GYR_H / 0.7;
    let t0 =
        t_h * (1.0 / (1.0 - om) - om / (2.0 * (1.0 - om).powf(1.5)) * (2.0 / om - 1.0).acosh());
    assert!(rel(c.t0_gyr(), t0) < 1e-10, "{} vs {t0}", c.t0_gyr());
    // Parametric solution a = Ω_m/(2(1−Ω_m)) (cosh η − 1),
    // H0 t = Ω_m/(2(1−Ω_m)^{3/2}) (sinh η − η).
    for eta in [0.01f64, 0.5, 1.0, 2.0, 4.0] {
        let a = om / (2.0 * (1.0 - om)) * (eta.cosh() - 1.0);
        let t = t_h * om / (2.0 * (1.0 - om).powf(1.5)) * (eta.sinh() - eta);
        assert!(rel(c.time_gyr(a), t) < 1e-9, "η = {eta}");
        assert!(rel(c.scale_factor_at_gyr(t), a) < 1e-9, "η = {eta}");
    }
    // Groth & Peebles (1975): D ∝ 1 + 3/x + 3√(1+x)/x^{3/2} ln(√(1+x) − √x), x = (1/Ω_m − 1)a.
    let gp = |a: f64| {
        let x = (1.0 / om - 1.0) * a;
        1.0 + 3.0 / x + 3.0 * (1.0 + x).sqrt() / x.powf(1.5) * ((1.0 + x).sqrt() - x.sqrt()).ln()
    };
    for a in [0.3, 0.5, 2.0, 10.0] {
        assert!(rel(c.growth(a), gp(a) / gp(1.0)) < 1e-9, "D({a})");
        assert!(rel(c.scale_factor_at_growth(gp(a) / gp(1.0)), a) < 1e-9);
    }
    // Growth freezes: D(∞)/D(1) = 1/gp(1) (gp → 1 as x → ∞); beyond that it is never reached.
    assert_eq!(c.scale_factor_at_growth(1.01 / gp(1.0)), f64::INFINITY);
}

#[test]
fn closed_model_parametric_solution() {
    let om = 2.0f64;
    let c = Cosmology::new(om, 0.0, 0.7).unwrap();
    assert_eq!(c.max_scale_factor(), Some(2.0));
    assert_eq!(lcdm().max_scale_factor(), None);
    let t_h = HUBBLE_TIME_GYR_H / 0.7;
    // a = Ω_m/(2(Ω_m−1)) (1 − cos η), H0 t = Ω_m/(2(Ω_m−1)^{3/2}) (η − sin η).
    for eta in [0.05f64, 1.0, 2.0, 3.0] {
        let a = om / (2.0 * (om - 1.0)) * (1.0 - eta.cos());
        let t = t_h * om / (2.0 * (om - 1.0).powf(1.5)) * (eta - eta.sin());
        assert!(
            rel(c.time_gyr(a), t) < 1e-9,
            "η = {eta}: {} vs {t}",
            c.time_gyr(a)
        );
        assert!(
            rel(c.scale_factor_at_gyr(t), a) < 1e-8,
            "η = {eta}: {} vs {a}",
            c.scale_factor_at_gyr(t)
        );
    }
    // The closed-model growing mode (the analytic continuation of Groth & Peebles 1975):
    // D ∝ −1 + 3/x − 3√(1−x)/x^{3/2} arcsin √x, x = (1 − 1/Ω_m) a, finite at a_max (x = 1).
    let dc = |a: f64| {
        let x = (1.0 - 1.0 / om) * a;
        -1.0 + 3.0 / x - 3.0 * (1.0 - x).sqrt() / x.powf(1.5) * x.sqrt().asin()
    };
    for a in [0.3, 0.5, 1.5, 1.999] {
        assert!(
            rel(c.growth(a), dc(a) / dc(1.0)) < 1e-9,
            "D({a}) = {}",
            c.growth(a)
        );
    }
    assert!(c.growth(2.0).is_nan());
    // D(a_max) is not reached while expanding.
    assert!(c.scale_factor_at_growth(1.01 * dc(2.0) / dc(1.0)).is_nan());
}

#[test]
fn inverses_round_trip() {
    for c in [
        lcdm(),
        Cosmology::new(0.3, 0.0, 0.7).unwrap(),
        Cosmology::new(0.25, 0.5, 0.6).unwrap(),
    ] {
        for a in [1e-4, 0.01, 0.2, 1.0, 1.7, 5.0] {
            assert!(rel(c.scale_factor_at_gyr(c.time_gyr(a)), a) < 1e-11);
            assert!(rel(c.scale_factor_at_t_over_t0(c.time_over_t0(a)), a) < 1e-11);
            assert!(rel(c.scale_factor_at_growth(c.growth(a)), a) < 1e-10);
        }
        assert!((c.growth(1.0) - 1.0).abs() < 1e-15);
        assert!((c.time_over_t0(1.0) - 1.0).abs() < 1e-15);
    }
    // Λ freezes growth at D(∞)/D(1) ≈ 1.30 for Ω_m = 0.3: D = 2 is never reached.
    assert_eq!(lcdm().scale_factor_at_growth(2.0), f64::INFINITY);
}

#[test]
fn ttt_growth_is_a_squared_dd_dt() {
    let c = lcdm();
    for a in [0.02, 0.3, 1.0, 2.0] {
        // dD/dt by finite differences in t (Gyr), converted to km/s per Mpc/h.
        let (t, dt) = (c.time_gyr(a), 1e-4 * c.time_gyr(a));
        let dd_dt = (c.growth(c.scale_factor_at_gyr(t + dt))
            - c.growth(c.scale_factor_at_gyr(t - dt)))
            / (2.0 * dt);
        // H0 = h/(9.78 Gyr) corresponds to 100 km/s per Mpc/h.
        let per_gyr_to_kms_per_mpch = 100.0 * HUBBLE_TIME_GYR_H / 0.7;
        let expect = a * a * dd_dt * per_gyr_to_kms_per_mpch;
        assert!(
            rel(c.ttt_growth(a), expect) < 1e-7,
            "a = {a}: {} vs {expect}",
            c.ttt_growth(a)
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Spherical collapse
// ---------------------------------------------------------------------------------------------

#[test]
fn eds_spherical_collapse_values() {
    use std::f64::consts::PI;
    let c = Cosmology::einstein_de_sitter(0.7);
    let dta = 3.0 / 20.0 * (6.0 * PI).powf(2.0 / 3.0);
    let dc = 3.0 / 5.0 * (1.5 * PI).powf(2.0 / 3.0);
    assert!((dta - 1.0624).abs() < 1e-4 && (dc - 1.6865).abs() < 1e-4);
    for a in [0.02, 1.0, 3.0] {
        assert!(rel(c.delta_turnaround(a), dta) < 1e-14);
        assert!(rel(c.delta_collapse(a), dc) < 1e-14);
    }
}

#[test]
fn eds_turnaround_time_formula() {
    let c = Cosmology::einstein_de_sitter(0.7);
    for d0 in [0.2, 0.8, 1.0624, 2.0, 10.0] {
        let a = c.turnaround_scale_factor(d0).unwrap();
        assert!(
            rel(c.time_over_t0(a), (DELTA_TURNAROUND_EDS / d0).powf(1.5)) < 1e-13,
            "δ0 = {d0}"
        );
        assert!(rel(c.turnaround_time_gyr(d0).unwrap(), c.time_gyr(a)) < 1e-14);
        // Collapse happens at twice the turnaround time.
        let ac = c.collapse_scale_factor(d0).unwrap();
        assert!(rel(c.time_gyr(ac), 2.0 * c.time_gyr(a)) < 1e-13);
    }
    assert_eq!(c.turnaround_scale_factor(0.0), None);
    assert_eq!(c.turnaround_scale_factor(-0.3), None);
}

#[test]
fn lcdm_collapse_threshold_matches_known_fit() {
    let c = lcdm();
    // δ_c ≈ (3/20)(12π)^{2/3} Ω_m(z)^{0.0055} (Mo & White 1996 fit to the exact Λ collapse).
    for a in [0.25, 0.5, 1.0] {
        let fit = DELTA_COLLAPSE_EDS * c.omega_m_at(a).powf(0.0055);
        assert!(
            rel(c.delta_collapse(a), fit) < 5e-4,
            "a = {a}: {} vs {fit}",
            c.delta_collapse(a)
        );
    }
    // Matter dominated at early times: back to Einstein–de Sitter.
    assert!(rel(c.delta_turnaround(1e-3), DELTA_TURNAROUND_EDS) < 1e-6);
    assert!(rel(c.delta_collapse(1e-3), DELTA_COLLAPSE_EDS) < 1e-6);
    // Open models: δ_c ≈ 1.686 Ω_m^{0.0185} (Lacey & Cole 1993).
    let open = Cosmology::new(0.3, 0.0, 0.7).unwrap();
    assert!(
        rel(
            open.delta_collapse(1.0),
            DELTA_COLLAPSE_EDS * 0.3f64.powf(0.0185)
        ) < 2e-3
    );
}

#[test]
fn lcdm_turnaround_is_consistent_and_can_fail() {
    let c = lcdm();
    for d0 in [1.3, 2.0, 5.0] {
        let a = c.turnaround_scale_factor(d0).unwrap();
        assert!(
            rel(d0 * c.growth(a), c.delta_turnaround(a)) < 1e-9,
            "δ0 = {d0}"
        );
        let ac = c.collapse_scale_factor(d0).unwrap();
        assert!(
            rel(d0 * c.growth(ac), c.delta_collapse(ac)) < 1e-9,
            "δ0 = {d0}"
        );
        assert!(rel(c.time_gyr(ac), 2.0 * c.time_gyr(a)) < 1e-10);
    }
    // Λ halts small perturbations for ever: a shell needs K > (3/2) Ω_m^{2/3} (2Ω_Λ)^{1/3},
    // i.e. δ0 > (3/5)(K/Ω_m) D̃(1) ≈ 1.17 today.
    let k_min = 1.5 * 0.3f64.powf(2.0 / 3.0) * 1.4f64.cbrt();
    let d0_min = 0.6 * k_min / 0.3 * c.growth_unnormalized(1.0);
    assert_eq!(c.turnaround_scale_factor(0.99 * d0_min), None);
    assert!(c.turnaround_scale_factor(1.01 * d0_min).is_some());
    assert_eq!(c.turnaround_time_gyr(0.5), None);
}

/// Integrates the shell and the background, y'' = −Ω_m/(2y²) + Ω_Λ y (τ = H0 t, y = R/R₀),
/// from linear growing-mode initial conditions at a_i, and checks that the shell turns around
/// (y' = 0) at the time the quadrature route predicts. Linear initial conditions are wrong at
/// O(δ_i) ∝ a_i, so the timing error from a_i = 1e-4 and 1e-5 is extrapolated to a_i → 0.
#[test]
fn spherical_turnaround_matches_shell_ode() {
    for (om, ol, d0) in [
        (0.3, 0.7, 2.0),
        (0.3, 0.7, 1.3),
        (0.3, 0.0, 1.0),
        (1.0 - 1e-9, 0.0, 1.5),
    ] {
        let c = Cosmology::new(om, ol, 0.7).unwrap();
        let t_h = HUBBLE_TIME_GYR_H / 0.7;
        let tau_ta = c.turnaround_time_gyr(d0).unwrap() / t_h;
        let a_ta = c.scale_factor_at_gyr(tau_ta * t_h);
        let timing_error = |a_i: f64| {
            let tau_i = c.time_gyr(a_i) / t_h;
            let da_i = a_i * c.e_of_a(a_i);
            let delta_i = d0 * c.growth(a_i);
            let f_i = c.growth_rate(a_i);
            let y = [
                a_i,
                da_i,
                a_i * (1.0 - delta_i / 3.0),
                da_i * (1.0 - (1.0 + f_i) * delta_i / 3.0),
            ];
            let rhs = |_t: f64, s: &[f64; 4]| {
                [
                    s[1],
                    -om / (2.0 * s[0] * s[0]) + ol * s[0],
                    s[3],
                    -om / (2.0 * s[2] * s[2]) + ol * s[2],
                ]
            };
            let opts = OdeOptions {
                rtol: 1e-13,
                atol: 1e-16,
                max_steps: 200_000,
            };
            let s = integrate_ode(rhs, tau_i, y, tau_ta, &opts).unwrap();
            // The background scale factor agrees with the t(a) inversion.
            assert!(rel(s[0], a_ta) < 1e-8, "({om},{ol}): {} vs {a_ta}", s[0]);
            // y' ≈ y''·(τ − τ_ta) near turnaround gives the implied timing error.
            let ydd = -om / (2.0 * s[2] * s[2]) + ol * s[2];
            s[3] / ydd / tau_ta
        };
        let (e4, e5) = (timing_error(1e-4), timing_error(1e-5));
        assert!(
            e4.abs() < 3e-4 && e5.abs() < 3e-5,
            "({om},{ol},{d0}): {e4}, {e5}"
        );
        let extrapolated = (10.0 * e5 - e4) / 9.0;
        assert!(
            extrapolated.abs() < 2e-7,
            "({om},{ol},{d0}): Δτ/τ → {extrapolated}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Power spectrum
// ---------------------------------------------------------------------------------------------

#[test]
fn transfer_functions_match_hand_values() {
    // Python, straight from the formulas with Γ = 0.21:
    //   EBW:  a, b, c, ν = 6.4/Γ, 3.0/Γ, 1.7/Γ, 1.13
    //         (1 + (a*k + (b*k)**1.5 + (c*k)**2)**ν)**(-1/ν)
    //         k = 0.01 → 0.7819090077112539, 0.1 → 0.1635263244044978, 1 → 0.006646052807636538
    //   BBKS: q = k/Γ; log(1+2.34q)/(2.34q) * (1+3.89q+(16.1q)**2+(5.46q)**3+(6.71q)**4)**-0.25
    //         k = 0.01 → 0.8184231759461802, 0.1 → 0.18257741278818382, 1 → 0.0069735803612007334
    let ebw = PowerSpectrum::normalized(Transfer::Ebw, 0.21, 1.0, 0.51).unwrap();
    let bbks = PowerSpectrum::normalized(Transfer::Bbks, 0.21, 1.0, 0.51).unwrap();
    for (k, t_ebw, t_bbks) in [
        (0.01, 0.781_909_007_711_253_9, 0.818_423_175_946_180_2),
        (0.1, 0.163_526_324_404_497_8, 0.182_577_412_788_183_82),
        (1.0, 0.006_646_052_807_636_538, 0.006_973_580_361_200_733_4),
    ] {
        assert!(
            rel(ebw.transfer_fn(k), t_ebw) < 1e-13,
            "EBW T({k}) = {}",
            ebw.transfer_fn(k)
        );
        assert!(
            rel(bbks.transfer_fn(k), t_bbks) < 1e-13,
            "BBKS T({k}) = {}",
            bbks.transfer_fn(k)
        );
    }
    for ps in [ebw, bbks] {
        assert_eq!(ps.transfer_fn(0.0), 1.0);
        assert!((ps.transfer_fn(1e-9) - 1.0).abs() < 1e-6);
        assert_eq!(ps.power(0.0), 0.0);
        assert_eq!(ps.power(-1.0), 0.0);
        assert!(
            rel(
                ps.power(0.3),
                ps.amplitude * 0.3 * ps.transfer_fn(0.3).powi(2)
            ) < 1e-15
        );
    }
}

#[test]
fn normalisation_reproduces_sigma8() {
    for transfer in [Transfer::Ebw, Transfer::Bbks] {
        for (gamma, n, s8) in [(0.21, 1.0, 0.51), (0.5, 0.96, 0.9), (0.1, 1.2, 1.3)] {
            let ps = PowerSpectrum::normalized(transfer, gamma, n, s8).unwrap();
            assert!(
                rel(ps.sigma_tophat(8.0), s8) < 1e-8,
                "{transfer:?} Γ = {gamma}"
            );
        }
    }
    let tau = PowerSpectrum::tau_cdm();
    assert_eq!(
        (tau.transfer, tau.gamma, tau.n, tau.sigma8),
        (Transfer::Ebw, 0.21, 1.0, 0.51)
    );
    assert!(rel(tau.sigma_tophat(8.0), 0.51) < 1e-12);
    for bad in [
        (0.0, 1.0, 0.5),
        (-0.2, 1.0, 0.5),
        (0.2, 1.0, 0.0),
        (0.2, f64::NAN, 0.5),
        (0.2, 5.0, 0.5),
    ] {
        assert!(
            PowerSpectrum::normalized(Transfer::Bbks, bad.0, bad.1, bad.2).is_err(),
            "{bad:?}"
        );
    }
}

/// An independent σ²(R): composite Simpson in ln k over [1e-6, 1e4] h/Mpc with 2·10⁵
/// intervals, using its own window and spectrum.
#[test]
fn sigma_matches_brute_force_and_decreases() {
    let ps = PowerSpectrum::normalized(Transfer::Bbks, 0.25, 1.0, 0.8).unwrap();
    let t = |k: f64| {
        let q = k / 0.25;
        (1.0 + 2.34 * q).ln() / (2.34 * q)
            * (1.0 + 3.89 * q + (16.1 * q).powi(2) + (5.46 * q).powi(3) + (6.71 * q).powi(4))
                .powf(-0.25)
    };
    let w = |x: f64| 3.0 * (x.sin() - x * x.cos()) / x.powi(3);
    for r in [0.5, 2.0, 8.0, 30.0] {
        let (lo, hi, n) = (1e-6f64.ln(), 1e4f64.ln(), 200_000usize);
        let h = (hi - lo) / n as f64;
        let mut s = 0.0;
        for i in 0..=n {
            let k = (lo + i as f64 * h).exp();
            let x = k * r;
            let wx = if x < 1e-2 { 1.0 - x * x / 10.0 } else { w(x) };
            let f = k.powi(3) * ps.amplitude * k * t(k).powi(2) * wx * wx;
            let c = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            s += c * f;
        }
        let brute = s * h / 3.0 / (2.0 * std::f64::consts::PI.powi(2));
        assert!(
            rel(ps.sigma_sq_tophat(r), brute) < 1e-8,
            "R = {r}: {} vs {brute}",
            ps.sigma_sq_tophat(r)
        );
        if r == 8.0 {
            // The normalisation, by an integral the code did not do.
            assert!(rel(brute, 0.8 * 0.8) < 1e-8, "σ8² = {brute}");
        }
    }
    let tau = PowerSpectrum::tau_cdm();
    let mut prev = f64::INFINITY;
    for i in 0..40 {
        let r = 0.1 * 1.2f64.powi(i);
        let s = tau.sigma_tophat(r);
        assert!(s < prev && s > 0.0, "σ({r}) = {s}");
        prev = s;
    }
    assert!(tau.sigma_tophat(0.0).is_nan() && tau.sigma_tophat(-1.0).is_nan());
}

#[test]
fn xi_at_zero_is_sigma_squared() {
    let ps = PowerSpectrum::tau_cdm();
    for big_r in [1.0, 2.0] {
        let s2 = ps.sigma_sq_tophat(big_r);
        assert!(rel(ps.xi_smoothed(0.0, big_r), s2) < 1e-14);
        // Continuity: ξ_M(r) = σ²(1 − O(r²/R²)).
        assert!(rel(ps.xi_smoothed(1e-5, big_r), s2) < 1e-9);
        assert_eq!(ps.xi_smoothed(-0.7, big_r), ps.xi_smoothed(0.7, big_r));
    }
}

/// ξ_M(r) against a separately coded composite Simpson rule in k with 10⁶ intervals on
/// [0, 300/R] (the neglected tail is ~1e-10 σ²).
#[test]
fn xi_matches_brute_force_integral() {
    let ps = PowerSpectrum::tau_cdm();
    let gamma = 0.21;
    let t = |k: f64| {
        let (a, b, c, nu) = (6.4 / gamma, 3.0 / gamma, 1.7 / gamma, 1.13f64);
        (1.0 + (a * k + (b * k).powf(1.5) + (c * k).powi(2)).powf(nu)).powf(-1.0 / nu)
    };
    let w = |x: f64| {
        if x < 1e-2 {
            1.0 - x * x / 10.0
        } else {
            3.0 * (x.sin() - x * x.cos()) / x.powi(3)
        }
    };
    for (r, big_r) in [(0.8, 1.0), (6.0, 1.0), (20.0, 2.0)] {
        let (k_max, n) = (300.0 / big_r, 1_000_000usize);
        let h = k_max / n as f64;
        let mut s = 0.0;
        for i in 1..=n {
            let k = i as f64 * h;
            let f = k * k * ps.amplitude * k * t(k).powi(2) * w(k * big_r).powi(2) * (k * r).sin()
                / (k * r);
            let c = if i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            s += c * f;
        }
        let brute = s * h / 3.0 / (2.0 * std::f64::consts::PI.powi(2));
        let xi = ps.xi_smoothed(r, big_r);
        let s2 = ps.sigma_sq_tophat(big_r);
        assert!(
            (xi - brute).abs() < 1e-8 * s2,
            "r = {r}, R = {big_r}: {xi} vs {brute}"
        );
    }
}

/// J_n(r) = ∫ dk k² P(k) W²(kR) K_n(kr) / 2π² for n = 3 and 5, with the kernels
/// K_n(x) = n ∫₀¹ t^{n−1} j₀(xt) dt written out in closed form here, against a separately
/// coded Simpson rule in k (as for ξ_M above); the same integral at r = 0 is σ8² at R = 8.
#[test]
fn j_n_matches_brute_force_integral() {
    let ps = PowerSpectrum::tau_cdm();
    let gamma = 0.21;
    let t = |k: f64| {
        let (a, b, c, nu) = (6.4 / gamma, 3.0 / gamma, 1.7 / gamma, 1.13f64);
        (1.0 + (a * k + (b * k).powf(1.5) + (c * k).powi(2)).powf(nu)).powf(-1.0 / nu)
    };
    // K_n(x) ≈ 1 − n x²/(6(n+2)) + n x⁴/(120(n+4)) where the closed forms cancel badly.
    let small =
        |n: f64, x: f64| 1.0 - n * x * x / (6.0 * (n + 2.0)) + n * x.powi(4) / (120.0 * (n + 4.0));
    let k3 = |x: f64| {
        if x < 1e-2 {
            small(3.0, x)
        } else {
            3.0 * (x.sin() - x * x.cos()) / x.powi(3)
        }
    };
    let k5 = |x: f64| {
        if x < 0.1 {
            small(5.0, x)
        } else {
            let (s, c) = x.sin_cos();
            5.0 * (-c / x.powi(2) + 3.0 * s / x.powi(3) + 6.0 * c / x.powi(4) - 6.0 * s / x.powi(5))
        }
    };
    let brute = |kernel: &dyn Fn(f64) -> f64, r: f64, big_r: f64| {
        let (k_max, n) = (300.0 / big_r, 1_000_000usize);
        let h = k_max / n as f64;
        let mut s = 0.0;
        for i in 1..=n {
            let k = i as f64 * h;
            let f = k * k * ps.amplitude * k * t(k).powi(2) * k3(k * big_r).powi(2) * kernel(k * r);
            let c = if i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            s += c * f;
        }
        s * h / 3.0 / (2.0 * std::f64::consts::PI.powi(2))
    };
    assert!(
        rel(brute(&|_| 1.0, 0.0, 8.0), 0.51 * 0.51) < 1e-6,
        "τCDM's σ8"
    );
    for big_r in [1.0, 2.0] {
        let s2 = ps.sigma_sq_tophat(big_r);
        for r in [0.5, 3.0, 12.0] {
            for (n, kernel) in [(3, &k3 as &dyn Fn(f64) -> f64), (5, &k5)] {
                let (j, b) = (ps.j_n(n, r, big_r), brute(kernel, r, big_r));
                assert!(
                    (j - b).abs() < 1e-8 * s2,
                    "J_{n}({r}) at R = {big_r}: {j} vs {b}"
                );
            }
        }
    }
}

#[test]
fn j_n_kernels_are_volume_averaged_sinc() {
    // K_n(x) = n ∫₀¹ t^{n−1} j₀(xt) dt, the generic J_n applied to ξ = j₀.
    for n in 1..=7u32 {
        for x in [0.0, 0.3, 2.0, 3.7, 10.0, 40.0] {
            let numeric = j_n_of(sinc, f64::from(n), x);
            assert!(
                (j_n_kernel(n, x) - numeric).abs() < 1e-10,
                "K_{n}({x}): {} vs {numeric}",
                j_n_kernel(n, x)
            );
        }
    }
    for x in [0.1, 1.0, 5.0] {
        assert_eq!(j_n_kernel(3, x), tophat_window(x));
    }
}

#[test]
fn j_n_of_power_law_identity() {
    // ξ = q^−γ gives J_n = n ξ(r)/(n − γ) for γ < n.
    for (n, gamma, r) in [
        (3.0, 1.5, 2.0),
        (5.0, 1.8, 0.5),
        (3.0, 0.5, 7.0),
        (5.0, 4.2, 1.0),
        (3.0, 2.7, 3.0),
    ] {
        let j = j_n_of(|q: f64| q.powf(-gamma), n, r);
        let exact = n * r.powf(-gamma) / (n - gamma);
        assert!(rel(j, exact) < 1e-9, "n = {n}, γ = {gamma}: {j} vs {exact}");
    }
    assert!(j_n_of(|q| q, 0.0, 1.0).is_nan());
    assert!(j_n_of(|q| q, 3.0, -1.0).is_nan());
    assert_eq!(j_n_of(|_| 2.0, 3.0, 0.0), 2.0);
}

#[test]
fn j_n_limits_and_cross_check_with_numeric_q_integral() {
    let ps = PowerSpectrum::tau_cdm();
    let big_r = 1.5;
    let s2 = ps.sigma_sq_tophat(big_r);
    for n in [3, 5] {
        assert!(rel(ps.j_n(n, 0.0, big_r), s2) < 1e-14);
        assert!(rel(ps.j_n(n, 1e-5, big_r), s2) < 1e-9);
        // Analytic q-integral inside the k-integral vs numeric q-integral of ξ_M.
        for r in [2.0, 8.0] {
            let analytic = ps.j_n(n, r, big_r);
            let numeric = j_n_of(|q| ps.xi_smoothed(q, big_r), f64::from(n), r);
            assert!(
                (analytic - numeric).abs() < 1e-8 * s2,
                "J_{n}({r}): {analytic} vs {numeric}"
            );
        }
    }
    // Other n through the general kernel, and n = 1 through the numeric route.
    for n in [1, 2, 4] {
        let analytic = ps.j_n(n, 3.0, big_r);
        let numeric = j_n_of(|q| ps.xi_smoothed(q, big_r), f64::from(n), 3.0);
        assert!(
            (analytic - numeric).abs() < 1e-8 * s2,
            "J_{n}: {analytic} vs {numeric}"
        );
    }
    assert!(ps.j_n(0, 1.0, big_r).is_nan());
    assert!(ps.j_n(3, -1.0, big_r).is_nan());
    assert!(ps.j_n(3, 1.0, 0.0).is_nan());
}

/// Timing of the statistics used by the spin-correlation model (run with --ignored --release).
#[test]
#[ignore]
fn timing_xi_and_j_n() {
    let ps = PowerSpectrum::tau_cdm();
    let _ = ps.sigma_tophat(1.0);
    for big_r in [0.5, 1.0, 2.0] {
        for r in [0.5, 3.0, 10.0, 30.0, 100.0] {
            let t = std::time::Instant::now();
            let reps = 20;
            for _ in 0..reps {
                std::hint::black_box(ps.xi_smoothed(r, big_r));
            }
            let t_xi = t.elapsed() / reps;
            let t = std::time::Instant::now();
            for _ in 0..reps {
                std::hint::black_box(ps.j_n(3, r, big_r));
                std::hint::black_box(ps.j_n(5, r, big_r));
            }
            let t_j = t.elapsed() / (2 * reps);
            println!("R = {big_r:4} r = {r:5}: ξ_M {t_xi:?}, J_n {t_j:?}");
        }
    }
}
