//! The grid evaluation of the top-hat smoothed derivatives against the exact Fourier sum and
//! against a plane wave's closed form.

// Explicit indices mirror the tensor formulas.
#![allow(clippy::needless_range_loop)]

use std::f64::consts::PI;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rustfft::num_complex::Complex64;
use ttt_core::field::{Fft3, frequency};
use ttt_core::progress::{Cancelled, NoProgress, Progress};
use ttt_core::spectrum::tophat_window;
use ttt_core::torque::tophat::{DisplacementField, SmoothedDerivatives, TophatEvaluation};

/// A Gaussian potential displacement S = −∇∇⁻²δ with P_δ ∝ k⁻² e^{−(k/k_Ny)²} (CDM-like on
/// the grid scale); Nyquist modes are kept, as in a real lattice's IC displacement.
fn gaussian_displacement(n: usize, box_size: f64, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut delta: Vec<Complex64> = (0..n * n * n)
        .map(|_| Complex64::new(rng.sample::<f64, _>(StandardNormal), 0.0))
        .collect();
    let fft = Fft3::new(n);
    fft.forward(&mut delta);
    let kf = 2.0 * PI / box_size;
    let k_ny = PI * n as f64 / box_size;
    let comps: Vec<Vec<f64>> = (0..3)
        .map(|axis| {
            let mut s: Vec<Complex64> = (0..n * n * n)
                .map(|idx| {
                    let f = [idx / (n * n), (idx / n) % n, idx % n].map(|i| frequency(i, n) as f64);
                    let k2 = kf * kf * (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
                    if k2 == 0.0 {
                        return Complex64::default();
                    }
                    let amp = (k2.powf(-1.0) * (-k2 / (k_ny * k_ny)).exp()).sqrt();
                    delta[idx] * Complex64::new(0.0, kf * f[axis] / k2) * amp
                })
                .collect();
            fft.inverse(&mut s);
            s.iter().map(|c| c.re / (n * n * n) as f64).collect()
        })
        .collect();
    (0..n * n * n)
        .map(|i| [comps[0][i], comps[1][i], comps[2][i]])
        .collect()
}

/// ‖a − b‖ / ‖b‖ for the gradient and the third derivatives.
fn relative_errors(a: &SmoothedDerivatives, b: &SmoothedDerivatives) -> (f64, f64) {
    let rel = |x: &[f64], y: &[f64]| {
        let d: f64 = x.iter().zip(y).map(|(p, q)| (p - q).powi(2)).sum();
        (d / y.iter().map(|q| q * q).sum::<f64>()).sqrt()
    };
    let g = |d: &SmoothedDerivatives| d.gradient.iter().flatten().copied().collect::<Vec<_>>();
    let h = |d: &SmoothedDerivatives| {
        d.hessian
            .iter()
            .flatten()
            .flatten()
            .copied()
            .collect::<Vec<_>>()
    };
    (rel(&g(a), &g(b)), rel(&h(a), &h(b)))
}

fn grid() -> TophatEvaluation {
    TophatEvaluation::Grid
}

/// The exact evaluation is the reference's sum in another order: equal to rounding.
fn assert_rounding(a: &SmoothedDerivatives, b: &SmoothedDerivatives) {
    let (g, h) = relative_errors(a, b);
    assert!(g < 1e-12 && h < 1e-12, "{g:e} {h:e}");
}

#[test]
fn grid_matches_the_exact_sum_at_random_points() {
    let (n, box_size) = (32, 40.0);
    let spacing = box_size / n as f64;
    let field = DisplacementField::new(&gaussian_displacement(n, box_size, 11), n, box_size);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let points: Vec<([f64; 3], f64)> = (0..50)
        .map(|_| {
            let q = [0; 3].map(|_| rng.random_range(-box_size..2.0 * box_size));
            let r = spacing * (rng.random::<f64>() * (9.0f64 / 2.9).ln()).exp() * 2.9;
            (q, r)
        })
        .collect();
    let exact = field
        .smoothed_many(&points, TophatEvaluation::Exact, &NoProgress)
        .unwrap();
    let approx = field.smoothed_many(&points, grid(), &NoProgress).unwrap();
    let (mut worst_g, mut worst_h) = (0.0f64, 0.0f64);
    for ((a, b), (q, r)) in approx.iter().zip(&exact).zip(&points) {
        assert_rounding(b, &field.smoothed_at(q, *r));
        let (g, h) = relative_errors(a, b);
        worst_g = worst_g.max(g);
        worst_h = worst_h.max(h);
    }
    // The documented bounds of the scheme.
    assert!(worst_g < 1e-6, "gradient: worst relative error {worst_g:e}");
    assert!(
        worst_h < 1e-5,
        "third derivatives: worst relative error {worst_h:e}"
    );
}

#[test]
fn grid_keeps_the_exact_sums_nyquist_modes() {
    // White-noise displacements: every Nyquist plane is as populated as any other, so a mirror
    // placed at −N/2 instead of +N/2 (or a Nyquist plane summed twice) would show at once.
    for n in [16, 15] {
        let box_size = 2.0 * n as f64;
        let spacing = box_size / n as f64;
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let disp: Vec<[f64; 3]> = (0..n * n * n)
            .map(|_| [0; 3].map(|_| rng.sample::<f64, _>(StandardNormal)))
            .collect();
        let field = DisplacementField::new(&disp, n, box_size);
        let points: Vec<([f64; 3], f64)> = (0..40)
            .map(|p| {
                let q = [0; 3].map(|_| rng.random_range(0.0..box_size));
                // Half of them on lattice points.
                let q = if p % 2 == 0 {
                    q.map(|x| (x / spacing).floor() * spacing)
                } else {
                    q
                };
                (q, spacing * rng.random_range(1.5..4.0))
            })
            .collect();
        let approx = field.smoothed_many(&points, grid(), &NoProgress).unwrap();
        for (a, (q, r)) in approx.iter().zip(&points) {
            let (g, h) = relative_errors(a, &field.smoothed_at(q, *r));
            assert!(g < 1e-6 && h < 1e-5, "n = {n}: {g:e} {h:e} at {q:?}");
        }
    }
}

#[test]
fn a_plane_wave_has_the_smoothed_analytic_derivatives() {
    // S = ε ẑ cos(k·q + φ): ∂_b S_a = −ε δ_az k_b sin θ, ∂_b∂_c S_a = −ε δ_az k_b k_c cos θ, each
    // times W(kR), then symmetrised as the evaluators do.
    let (n, box_size, eps, phi) = (24, 30.0, 0.3, 0.7);
    let kf = 2.0 * PI / box_size;
    let kv = [1.0, -2.0, 3.0].map(|m| m * kf);
    let spacing = box_size / n as f64;
    let disp: Vec<[f64; 3]> = (0..n * n * n)
        .map(|idx| {
            let q = [idx / (n * n), (idx / n) % n, idx % n].map(|i| i as f64 * spacing);
            let th = kv[0] * q[0] + kv[1] * q[1] + kv[2] * q[2] + phi;
            [0.0, 0.0, eps * th.cos()]
        })
        .collect();
    let field = DisplacementField::new(&disp, n, box_size);
    let points = [
        ([3.3, -7.71, 12.05], 3.7 * spacing),
        ([29.9, 0.4, 5.5], 8.2 * spacing),
    ];
    let kmag = (kv[0] * kv[0] + kv[1] * kv[1] + kv[2] * kv[2]).sqrt();
    let z = |a: usize| if a == 2 { 1.0 } else { 0.0 };
    for (evaluation, tol) in [(TophatEvaluation::Exact, 1e-12), (grid(), 1e-5)] {
        let got = field
            .smoothed_many(&points, evaluation, &NoProgress)
            .unwrap();
        for (d, (q, r)) in got.iter().zip(&points) {
            let th = kv[0] * q[0] + kv[1] * q[1] + kv[2] * q[2] + phi;
            let w = tophat_window(kmag * r);
            let want = SmoothedDerivatives {
                gradient: std::array::from_fn(|a| {
                    std::array::from_fn(|b| {
                        -eps * w * th.sin() * (z(a) * kv[b] + z(b) * kv[a]) / 2.0
                    })
                }),
                hessian: std::array::from_fn(|a| {
                    std::array::from_fn(|b| {
                        std::array::from_fn(|c| {
                            -eps * w
                                * th.cos()
                                * (z(a) * kv[b] * kv[c]
                                    + z(b) * kv[a] * kv[c]
                                    + z(c) * kv[a] * kv[b])
                                / 3.0
                        })
                    })
                }),
            };
            let (g, h) = relative_errors(d, &want);
            assert!(g < tol && h < tol, "{evaluation:?}: {g:e} {h:e}");
        }
    }
}

#[test]
fn edge_cases_follow_the_documentation() {
    let (n, box_size) = (8, 8.0);
    let field = DisplacementField::new(&gaussian_displacement(n, box_size, 3), n, box_size);
    for evaluation in [TophatEvaluation::Exact, grid(), TophatEvaluation::Auto] {
        assert!(
            field
                .smoothed_many(&[], evaluation, &NoProgress)
                .unwrap()
                .is_empty()
        );
    }
    let q = [1.3, 2.2, 7.9];
    let points = [
        (q, 0.0),
        (q, -3.0),
        (q, 0.4),
        (q, f64::NAN),
        ([f64::INFINITY, 0.0, 0.0], 3.0),
    ];
    let got = field.smoothed_many(&points, grid(), &NoProgress).unwrap();
    // R = 0 and radii below a spacing are summed exactly; negative radii act as |R|.
    let exact = field
        .smoothed_many(&points, TophatEvaluation::Exact, &NoProgress)
        .unwrap();
    assert_eq!(got[0], exact[0]);
    assert_eq!(got[2], exact[2]);
    assert_rounding(&got[0], &field.smoothed_at(&q, 0.0));
    assert_rounding(&got[2], &field.smoothed_at(&q, 0.4));
    let (g, h) = relative_errors(&got[1], &field.smoothed_at(&q, 3.0));
    assert!(g < 1e-6 && h < 1e-5, "{g:e} {h:e}");
    for d in &got[3..] {
        assert!(d.gradient.iter().flatten().all(|v| v.is_nan()));
        assert!(d.hessian.iter().flatten().flatten().all(|v| v.is_nan()));
    }
    // Auto on a small problem is the exact sum.
    let auto = field
        .smoothed_many(&points[..3], TophatEvaluation::Auto, &NoProgress)
        .unwrap();
    assert_eq!(auto, exact[..3]);
}

/// Counts reports and cancels after `limit` of them.
struct CancelAfter {
    reports: AtomicUsize,
    limit: usize,
    last: std::sync::Mutex<f64>,
    cancelled: AtomicBool,
}

impl Progress for CancelAfter {
    fn report(&self, stage: &str, fraction: f64) {
        assert_eq!(stage, "tophat");
        assert!((0.0..=1.0).contains(&fraction));
        let mut last = self.last.lock().unwrap();
        *last = last.max(fraction);
        if self.reports.fetch_add(1, Ordering::Relaxed) + 1 >= self.limit {
            self.cancelled.store(true, Ordering::Relaxed);
        }
    }

    fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }
}

#[test]
fn progress_reaches_one_and_cancellation_stops() {
    let (n, box_size) = (16, 16.0);
    let field = DisplacementField::new(&gaussian_displacement(n, box_size, 4), n, box_size);
    let points: Vec<([f64; 3], f64)> = (0..20)
        .map(|i| ([i as f64, 1.0, 2.0], 3.0 + 0.2 * i as f64))
        .collect();
    for evaluation in [TophatEvaluation::Exact, grid()] {
        let full = CancelAfter {
            reports: AtomicUsize::new(0),
            limit: usize::MAX,
            last: std::sync::Mutex::new(0.0),
            cancelled: AtomicBool::new(false),
        };
        field.smoothed_many(&points, evaluation, &full).unwrap();
        assert_eq!(*full.last.lock().unwrap(), 1.0);
        let early = CancelAfter { limit: 3, ..full };
        early.reports.store(0, Ordering::Relaxed);
        early.cancelled.store(false, Ordering::Relaxed);
        assert_eq!(
            field.smoothed_many(&points, evaluation, &early),
            Err(Cancelled)
        );
    }
}

/// The cost of the grid evaluation on 128³ with 2000 haloes, and of the exact sum per point and
/// mode (run by hand: `/usr/bin/time -v cargo test --release -p ttt-core --test tophat_grid
/// timing_128 -- --ignored --nocapture`).
#[test]
#[ignore = "a timing, about a minute"]
fn timing_128() {
    let (n, box_size) = (128, 75.0);
    let spacing = box_size / n as f64;
    let field = DisplacementField::new(&gaussian_displacement(n, box_size, 1), n, box_size);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // Haloes of 100 to 3000 particles: R = (3M/4π)^(1/3) spacings, M ∝ M⁻² (log-uniform in M·M).
    let points: Vec<([f64; 3], f64)> = (0..2000)
        .map(|_| {
            let m = 100.0 / (1.0 - rng.random::<f64>() * (1.0 - 100.0 / 3000.0));
            let q = [0; 3].map(|_| rng.random::<f64>() * box_size);
            (q, spacing * (3.0 * m / (4.0 * PI)).cbrt())
        })
        .collect();
    let start = std::time::Instant::now();
    let exact = field
        .smoothed_many(&points[..8], TophatEvaluation::Exact, &NoProgress)
        .unwrap();
    let t_exact = start.elapsed().as_secs_f64();
    println!(
        "exact: {t_exact:.2} s for 8 points, {:.1} ns per point and mode",
        t_exact / 8.0 / (n * n * n) as f64 * 1e9
    );
    let start = std::time::Instant::now();
    let approx = field.smoothed_many(&points, grid(), &NoProgress).unwrap();
    println!(
        "grid: {:.1} s for 2000 points",
        start.elapsed().as_secs_f64()
    );
    for (a, b) in approx.iter().zip(&exact) {
        let (g, h) = relative_errors(a, b);
        println!("  relative errors {g:.1e} {h:.1e}");
    }
}

#[test]
fn gradients_alone_are_the_same_gradients() {
    // Leaving out the third derivatives skips transforms and sums, never changes a gradient.
    let (n, box_size) = (16, 20.0);
    let spacing = box_size / n as f64;
    let field = DisplacementField::new(&gaussian_displacement(n, box_size, 3), n, box_size);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // Radii on both sides of the grid's exact-sum threshold of one spacing.
    let points: Vec<([f64; 3], f64)> = (0..20)
        .map(|_| {
            let q = [0; 3].map(|_| rng.random_range(0.0..box_size));
            (q, spacing * rng.random_range(0.5..4.0))
        })
        .collect();
    for evaluation in [TophatEvaluation::Exact, grid()] {
        let full = field
            .smoothed_many(&points, evaluation, &NoProgress)
            .unwrap();
        let alone = field
            .smoothed_many_with(&points, evaluation, false, &NoProgress)
            .unwrap();
        for (a, f) in alone.iter().zip(&full) {
            assert_eq!(a.gradient, f.gradient, "{evaluation:?}");
            assert!(a.hessian.iter().flatten().flatten().all(|v| v.is_nan()));
            assert!(f.hessian.iter().flatten().flatten().all(|v| v.is_finite()));
        }
    }
}
