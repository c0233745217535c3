//! The analytic alignment models of §8: the direct estimate of a recovers the a of spins drawn
//! from the Lee–Pen ansatz, with a calibrated error; eq. 19 in its verified form equals the Wick
//! contraction of a tidal-tensor correlation computed by direct quadrature (and the printed
//! form does not); ξ_M and J_n agree with independent integrations; the measured spectrum of
//! Zel'dovich initial conditions matches its input within cosmic variance, and a plane wave
//! exactly.

// Explicit indices mirror the tensor formulas.
#![allow(clippy::needless_range_loop)]

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use ttt_core::alignment::{
    LinearStatistics, MeasuredSpectrum, catelan_porciani, catelan_porciani_as_printed,
    direct_amplitude, fit_amplitude, lee_pen, model_points,
};
use ttt_core::cosmology::Cosmology;
use ttt_core::field::frequency;
use ttt_core::numerics::gauss_legendre;
use ttt_core::spectrum::{PowerSpectrum, j_n_kernel, j_n_of, sinc, tophat_window};
use ttt_core::synth::ic::{displacement_from_density, gaussian_field_k, lattice_site};
use ttt_core::torque::tophat::DisplacementField;

type Mat = [[f64; 3]; 3];

/// The demo universe's lattice: 64³ particles in 21.1375 Mpc/h (the paper's particle mass).
const DEMO_N: usize = 64;
const DEMO_BOX: f64 = 21.1375;
const DEMO_SEED: u64 = 20020325;

/// Top-hat radius of a 100-particle halo on a lattice of spacing `spacing`.
fn halo_radius(spacing: f64) -> f64 {
    (3.0 * 100.0 / (4.0 * PI)).cbrt() * spacing
}

fn mat_mul(a: &Mat, b: &Mat) -> Mat {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn trace(a: &Mat) -> f64 {
    a[0][0] + a[1][1] + a[2][2]
}

/// A symmetric matrix with independent Gaussian entries (trace included).
fn random_symmetric(rng: &mut ChaCha8Rng) -> Mat {
    let mut t = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in i..3 {
            t[i][j] = rng.sample(StandardNormal);
            t[j][i] = t[i][j];
        }
    }
    t
}

/// T̂ = T′/√(T′:T′).
fn unit_traceless(t: &Mat) -> Mat {
    let tr = trace(t) / 3.0;
    let tp: Mat =
        std::array::from_fn(|i| std::array::from_fn(|j| t[i][j] - if i == j { tr } else { 0.0 }));
    let norm = tp.iter().flatten().map(|c| c * c).sum::<f64>().sqrt();
    tp.map(|r| r.map(|c| c / norm))
}

fn random_unit(rng: &mut ChaCha8Rng) -> [f64; 3] {
    let v: [f64; 3] = std::array::from_fn(|_| rng.sample(StandardNormal));
    let n = v.iter().map(|c| c * c).sum::<f64>().sqrt();
    v.map(|c| c / n)
}

/// A unit vector from f(n) ∝ 1 + (15a/2) nᵀ(I/3 − T̂²)n, whose second moment is exactly eq. 15,
/// ⟨nnᵀ⟩ = I/3 + a(I/3 − T̂²) (⟨nn nᵀBn⟩ = 2B/15 for isotropic n and traceless B), by
/// rejection; nᵀ(I/3 − T̂²)n ∈ [−1/3, 1/3], so f ≥ 0 for |a| ≤ 0.4.
fn ansatz_spin(rng: &mut ChaCha8Rng, t_hat_sq: &Mat, a: f64) -> [f64; 3] {
    let c = 7.5 * a;
    let bound = 1.0 + c.abs() / 3.0;
    loop {
        let n = random_unit(rng);
        let q: f64 = (0..3)
            .map(|i| (0..3).map(|j| n[i] * t_hat_sq[i][j] * n[j]).sum::<f64>())
            .sum();
        if rng.random::<f64>() * bound < 1.0 + c * (1.0 / 3.0 - q) {
            return n;
        }
    }
}

/// `count` haloes whose spins follow eq. 15 with amplitude `a` about random Gaussian shears;
/// spins get random lengths and shears random scales and traces, which must not matter.
fn ansatz_haloes(seed: u64, count: usize, a: f64) -> (Vec<[f64; 3]>, Vec<Mat>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut spins = Vec::with_capacity(count);
    let mut shears = Vec::with_capacity(count);
    for _ in 0..count {
        let t = random_symmetric(&mut rng);
        let th = unit_traceless(&t);
        let n = ansatz_spin(&mut rng, &mat_mul(&th, &th), a);
        let len = 0.1 + 10.0 * rng.random::<f64>();
        spins.push(n.map(|c| c * len));
        let scale = 1e-3 + rng.random::<f64>();
        shears.push(t.map(|r| r.map(|c| c * scale)));
    }
    (spins, shears)
}

#[test]
fn direct_amplitude_recovers_the_ansatz_amplitude() {
    for (seed, a) in [(1, -0.2), (2, 0.0), (3, 0.07), (4, 0.28), (5, 0.4)] {
        let (spins, shears) = ansatz_haloes(seed, 20_000, a);
        let est = direct_amplitude(&spins, &shears).unwrap();
        println!("a = {a}: {:.4} ± {:.4}", est.a, est.error);
        assert_eq!(est.haloes, 20_000);
        assert!((est.a - a).abs() < 3.0 * est.error, "a = {a}: {est:?}");
        // Var(nᵀT̂²n) is of order 0.02: the error must be of the expected size, not inflated.
        assert!(est.error > 0.003 && est.error < 0.008, "{est:?}");
    }
}

#[test]
fn direct_amplitude_error_is_calibrated() {
    let a = 0.2;
    let runs: Vec<_> = (0..100)
        .map(|seed| {
            let (spins, shears) = ansatz_haloes(1000 + seed, 1000, a);
            direct_amplitude(&spins, &shears).unwrap()
        })
        .collect();
    let m = runs.len() as f64;
    let mean = runs.iter().map(|r| r.a).sum::<f64>() / m;
    let spread = (runs.iter().map(|r| (r.a - mean).powi(2)).sum::<f64>() / (m - 1.0)).sqrt();
    let quoted = runs.iter().map(|r| r.error).sum::<f64>() / m;
    println!("100 × 1000 haloes: mean {mean:.4}, spread {spread:.4}, quoted {quoted:.4}");
    // 100 runs: the sample spread is known to ~7 %.
    assert!(
        (0.8..1.2).contains(&(spread / quoted)),
        "{spread} vs {quoted}"
    );
    assert!((mean - a).abs() < 3.0 * spread / m.sqrt(), "{mean}");
}

#[test]
fn isotropic_spins_give_no_alignment_and_degenerate_haloes_are_skipped() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let mut spins: Vec<[f64; 3]> = (0..20_000)
        .map(|_| std::array::from_fn(|_| rng.sample(StandardNormal)))
        .collect();
    let mut shears: Vec<Mat> = (0..20_000).map(|_| random_symmetric(&mut rng)).collect();
    let est = direct_amplitude(&spins, &shears).unwrap();
    println!("isotropic: {:.4} ± {:.4}", est.a, est.error);
    assert!(est.a.abs() < 3.0 * est.error, "{est:?}");

    // Zero spin, isotropic shear and non-finite input are skipped, leaving the result as is.
    spins.extend([
        [0.0; 3],
        [1.0, 2.0, 3.0],
        [f64::NAN, 0.0, 1.0],
        [1.0, 0.0, 0.0],
    ]);
    let iso = [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]];
    shears.extend([random_symmetric(&mut rng), iso, random_symmetric(&mut rng)]);
    shears.push([[f64::INFINITY, 0.0, 0.0], [0.0; 3], [0.0; 3]]);
    assert_eq!(direct_amplitude(&spins, &shears), Some(est));

    // The sign, scale and trace of T and the length and sense of L do not matter.
    let flipped: Vec<Mat> = shears
        .iter()
        .map(|t| {
            std::array::from_fn(|i| {
                std::array::from_fn(|j| -3.0 * t[i][j] + if i == j { 5.0 } else { 0.0 })
            })
        })
        .collect();
    let reversed: Vec<[f64; 3]> = spins.iter().map(|l| l.map(|c| -0.01 * c)).collect();
    let other = direct_amplitude(&reversed, &flipped).unwrap();
    assert_eq!(other.haloes, est.haloes);
    assert!((other.a - est.a).abs() < 1e-12 && (other.error - est.error).abs() < 1e-12);

    // Closed forms: T̂² = diag(½, 0, ½) for T = diag(1, 0, −1); a spin along x has L̂ᵀT̂²L̂ = ½
    // (a = −1), along y 0 (a = 2).
    let t = [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]];
    let x = direct_amplitude(&[[1.0, 0.0, 0.0], [-2.0, 0.0, 0.0]], &[t, t]).unwrap();
    assert!((x.a + 1.0).abs() < 1e-15 && x.error.abs() < 1e-15);
    let y = direct_amplitude(&[[0.0, 1.0, 0.0], [0.0, 3.0, 0.0]], &[t, t]).unwrap();
    assert!((y.a - 2.0).abs() < 1e-15);
    assert_eq!(direct_amplitude(&[], &[]), None);
    assert_eq!(direct_amplitude(&[[1.0, 0.0, 0.0]], &[t]), None);
}

#[test]
fn eta2_under_the_ansatz_is_a_squared_times_the_shear_correlation() {
    // Σ_ij M_ij M′_ij − 1/3 = a² (tr(T̂²T̂′²) − 1/3) for M = (1 + a)/3 I − aT̂², and tr T̂⁴ = ½.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..20 {
        let a: f64 = rng.random_range(-1.0..1.0);
        let (t, tp) = (
            unit_traceless(&random_symmetric(&mut rng)),
            unit_traceless(&random_symmetric(&mut rng)),
        );
        let (t2, tp2) = (mat_mul(&t, &t), mat_mul(&tp, &tp));
        let m = |s: &Mat| -> Mat {
            std::array::from_fn(|i| {
                std::array::from_fn(|j| {
                    (1.0 + a) / 3.0 * if i == j { 1.0 } else { 0.0 } - a * s[i][j]
                })
            })
        };
        let (mm, mmp) = (m(&t2), m(&tp2));
        let lhs: f64 = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| mm[i][j] * mmp[i][j])
            .sum::<f64>()
            - 1.0 / 3.0;
        let rhs = a * a * (trace(&mat_mul(&t2, &tp2)) - 1.0 / 3.0);
        assert!((lhs - rhs).abs() < 1e-14, "{lhs} vs {rhs}");
        assert!((trace(&mat_mul(&t2, &t2)) - 0.5).abs() < 1e-14);
    }
    // Monte Carlo at r = 0 (the same shear for both spins): η₂ = a²/6, which is eq. 18 there.
    let a = 0.4;
    let pairs = 40_000;
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let values: Vec<f64> = (0..pairs)
        .map(|_| {
            let t = unit_traceless(&random_symmetric(&mut rng));
            let t2 = mat_mul(&t, &t);
            let (l, lp) = (ansatz_spin(&mut rng, &t2, a), ansatz_spin(&mut rng, &t2, a));
            (l[0] * lp[0] + l[1] * lp[1] + l[2] * lp[2]).powi(2)
        })
        .collect();
    let mean = values.iter().sum::<f64>() / pairs as f64;
    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / pairs as f64).sqrt();
    let eta2 = mean - 1.0 / 3.0;
    let model = a * a * lee_pen(1.3, 1.3);
    println!(
        "η₂(0): Monte Carlo {eta2:.5} ± {:.5}, a²/6 = {model:.5}",
        sd / (pairs as f64).sqrt()
    );
    assert!((eta2 - model).abs() < 4.0 * sd / (pairs as f64).sqrt());
}

/// Calls `f(k, weight)` for composite 16-point Gauss–Legendre nodes on [k_lo, k_max]: panels
/// logarithmic (ratio e^0.25) until they are `h_lin` wide, then `h_lin` wide.
fn k_quadrature(k_lo: f64, k_max: f64, h_lin: f64, mut f: impl FnMut(f64, f64)) {
    let (x, w) = gauss_legendre(16);
    let mut k = k_lo;
    while k < k_max {
        let next = (k + (k * 0.25f64.exp_m1()).min(h_lin)).min(k_max);
        let (mid, half) = (0.5 * (k + next), 0.5 * (next - k));
        for (xi, wi) in x.iter().zip(&w) {
            f(mid + half * xi, wi * half);
        }
        k = next;
    }
}

/// C_abcd(r) = ⟨T_ab(x) T_cd(x + r)⟩ for the traceless tidal tensor of the top-hat smoothed
/// field, r along z, by direct quadrature of ∫d³k/(2π)³ P W² (k̂k̂ − I/3)(k̂k̂ − I/3) cos(k·r):
/// Gauss–Legendre in k and μ, and in φ the 8-point periodic rule (exact for the trigonometric
/// polynomials of degree ≤ 4 that occur). The angular integrand of a monomial k̂_x^α k̂_y^β k̂_z^q
/// factorises into ∫(1 − μ²)^((α+β)/2) μ^q cos(krμ) dμ times ∫cos^αφ sin^βφ dφ.
fn tidal_correlation(ps: &PowerSpectrum, radius: f64, r: f64) -> [[[[f64; 3]; 3]; 3]; 3] {
    let (gx, gw) = gauss_legendre(16);
    // g[p][q] = ∫ k²dk/(2π)³ P W² ∫_{−1}^{1} (1 − μ²)^p μ^q cos(krμ) dμ for even q.
    let mut g = [[0.0; 5]; 3];
    let h_lin = 2.0 * PI / (r + 2.0 * radius);
    k_quadrature(1e-5, 200.0 / radius, h_lin, |k, wk| {
        let w = tophat_window(k * radius);
        let pk = wk * k * k * ps.power(k) * w * w / (8.0 * PI * PI * PI);
        let x = k * r;
        // The μ-integrand is even: twice ∫₀¹, on panels of at most 4 radians of phase.
        let panels = 1 + (x / 4.0).ceil() as usize;
        let mut mom = [[0.0; 5]; 3];
        for p in 0..panels {
            let (lo, hi) = (p as f64 / panels as f64, (p + 1) as f64 / panels as f64);
            let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
            for (xi, wi) in gx.iter().zip(&gw) {
                let mu = mid + half * xi;
                let c = 2.0 * wi * half * (x * mu).cos();
                let (s2, m2) = (1.0 - mu * mu, mu * mu);
                mom[0][0] += c;
                mom[1][0] += c * s2;
                mom[0][2] += c * m2;
                mom[2][0] += c * s2 * s2;
                mom[1][2] += c * s2 * m2;
                mom[0][4] += c * m2 * m2;
            }
        }
        for p in 0..3 {
            for q in [0, 2, 4] {
                g[p][q] += pk * mom[p][q];
            }
        }
    });
    let phi = |alpha: i32, beta: i32| -> f64 {
        (0..8)
            .map(|m| {
                let f = 2.0 * PI * (m as f64 + 0.5) / 8.0;
                2.0 * PI / 8.0 * f.cos().powi(alpha) * f.sin().powi(beta)
            })
            .sum()
    };
    // ∫ k̂_{i1}…k̂_{in} with the weights above, for index lists of length 0, 2 or 4.
    let monomial = |idx: &[usize]| -> f64 {
        let count = |c| idx.iter().filter(|&&i| i == c).count() as i32;
        let (alpha, beta, q) = (count(0), count(1), count(2) as usize);
        if q % 2 == 1 {
            return 0.0;
        }
        phi(alpha, beta) * g[((alpha + beta) / 2) as usize][q]
    };
    let d = |a: usize, b: usize| if a == b { 1.0 } else { 0.0 };
    std::array::from_fn(|a| {
        std::array::from_fn(|b| {
            std::array::from_fn(|c| {
                std::array::from_fn(|e| {
                    monomial(&[a, b, c, e])
                        - d(a, b) * monomial(&[c, e]) / 3.0
                        - d(c, e) * monomial(&[a, b]) / 3.0
                        + d(a, b) * d(c, e) * monomial(&[]) / 9.0
                })
            })
        })
    })
}

/// The connected Wick terms Σ C_ikil C_kjlj + C_iklj C_kjil.
fn wick(c: &[[[[f64; 3]; 3]; 3]; 3]) -> f64 {
    let mut sum = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                for l in 0..3 {
                    sum += c[i][k][i][l] * c[k][j][l][j] + c[i][k][l][j] * c[k][j][i][l];
                }
            }
        }
    }
    sum
}

#[test]
fn eq19_verified_form_is_the_wick_contraction_of_the_tidal_correlation() {
    let ps = PowerSpectrum::tau_cdm();
    let radius = halo_radius(DEMO_BOX / DEMO_N as f64);
    let sigma_sq = ps.sigma_sq_tophat(radius);
    let c0 = tidal_correlation(&ps, radius, 0.0);
    let tt: f64 = (0..3)
        .flat_map(|a| (0..3).map(move |b| (a, b)))
        .map(|(a, b)| c0[a][b][a][b])
        .sum();
    // ⟨T:T⟩ = 2σ²/3; at r = 0 the Wick expression is ⟨trT⁴⟩/⟨trT²⟩² − 1/3 = 11/30.
    println!(
        "⟨T:T⟩/(2σ²/3) − 1 = {:.2e}",
        tt / (2.0 * sigma_sq / 3.0) - 1.0
    );
    assert!(
        (tt / (2.0 * sigma_sq / 3.0) - 1.0).abs() < 1e-8,
        "{tt} vs {sigma_sq}"
    );
    assert!((wick(&c0) / (tt * tt) - 11.0 / 30.0).abs() < 1e-12);
    assert!((catelan_porciani(sigma_sq, sigma_sq, sigma_sq, sigma_sq) - 11.0 / 30.0).abs() < 1e-13);
    assert!((catelan_porciani_as_printed(1.0, 1.0, 1.0, 1.0) - 0.2).abs() < 1e-15);

    println!("R = {radius:.4} Mpc/h, σ² = {sigma_sq:.5}");
    println!("    r      Wick      eq.19 (verified)  eq.19 (printed)  eq.18");
    for r in [0.5, 1.0, 2.0, 3.0, 6.0, 10.0, 15.0] {
        let eta = wick(&tidal_correlation(&ps, radius, r)) / (tt * tt);
        let (xi, j3, j5) = (
            ps.xi_smoothed(r, radius),
            ps.j_n(3, r, radius),
            ps.j_n(5, r, radius),
        );
        let verified = catelan_porciani(xi, j3, j5, sigma_sq);
        let printed = catelan_porciani_as_printed(xi, j3, j5, sigma_sq);
        println!(
            "{r:5.1} {eta:.6e} {verified:.6e} ({:+.1e}) {printed:.6e} {:.6e}",
            verified / eta - 1.0,
            lee_pen(xi, sigma_sq)
        );
        assert!(
            (verified / eta - 1.0).abs() < 1e-6,
            "r = {r}: {verified} vs {eta}"
        );
        // The printed coefficients are off by more than the quadrature could ever be.
        assert!(
            (printed / eta - 1.0).abs() > 0.02,
            "r = {r}: {printed} vs {eta}"
        );
    }
}

#[test]
fn power_law_correlations_give_eta2_proportional_to_xi_squared() {
    for gamma in [0.5f64, 1.0, 1.8, 2.5] {
        let xi = |q: f64| q.powf(-gamma);
        let j3_coef = 3.0 / (3.0 - gamma);
        let j5_coef = 5.0 / (5.0 - gamma);
        // The coefficient of ξ²/σ⁴ that follows from J_n = nξ/(n − γ), in closed form.
        let g = gamma;
        let c = (2.0 * g.powi(4) - 10.0 * g.powi(3) + 79.0 * g * g - 176.0 * g + 165.0)
            / (2.0 * (3.0 - g).powi(2) * (5.0 - g).powi(2));
        let c_printed = (g.powi(4) - 4.0 * g.powi(3) + 28.0 * g * g - 48.0 * g + 45.0)
            / ((3.0 - g).powi(2) * (5.0 - g).powi(2));
        for r in [0.3, 2.0, 7.0] {
            let (j3, j5) = (j_n_of(xi, 3.0, r), j_n_of(xi, 5.0, r));
            assert!(
                (j3 / (j3_coef * xi(r)) - 1.0).abs() < 1e-9,
                "γ = {gamma}, J3({r})"
            );
            assert!(
                (j5 / (j5_coef * xi(r)) - 1.0).abs() < 1e-9,
                "γ = {gamma}, J5({r})"
            );
            let sigma_sq = 1.7;
            let scale = xi(r) * xi(r) / (sigma_sq * sigma_sq);
            let eta = catelan_porciani(xi(r), j3, j5, sigma_sq);
            assert!((eta / (c * scale) - 1.0).abs() < 1e-8, "γ = {gamma}: {eta}");
            let printed = catelan_porciani_as_printed(xi(r), j3, j5, sigma_sq);
            assert!((printed / (c_printed * scale) - 1.0).abs() < 1e-8);
            assert!((lee_pen(xi(r), sigma_sq) / scale - 1.0 / 6.0).abs() < 1e-15);
        }
    }
}

/// (1/2π²) ∫ k² P W²(kR) K(k) dk by brute force: fine composite Gauss–Legendre to kR = 2000.
fn brute_force(ps: &PowerSpectrum, radius: f64, r: f64, kernel: impl Fn(f64) -> f64) -> f64 {
    let mut sum = 0.0;
    k_quadrature(1e-6, 2000.0 / radius, PI / (r + 2.0 * radius), |k, w| {
        let win = tophat_window(k * radius);
        sum += w * k * k * ps.power(k) * win * win * kernel(k);
    });
    sum / (2.0 * PI * PI)
}

#[test]
fn smoothed_statistics_agree_with_independent_integrations() {
    let ps = PowerSpectrum::tau_cdm();
    let radius = halo_radius(DEMO_BOX / DEMO_N as f64);
    let sigma_sq = ps.sigma_sq_tophat(radius);
    let brute_sigma = brute_force(&ps, radius, 0.0, |_| 1.0);
    assert!(
        (sigma_sq / brute_sigma - 1.0).abs() < 1e-8,
        "{sigma_sq} vs {brute_sigma}"
    );
    for r in [0.5, 1.0, 3.0, 6.0, 15.0] {
        let xi = LinearStatistics::xi(&ps, r, radius);
        let brute = brute_force(&ps, radius, r, |k| sinc(k * r));
        println!("ξ_M({r}) = {xi:.10e}, brute force {brute:.10e}");
        assert!((xi / brute - 1.0).abs() < 1e-7, "ξ({r})");
    }
    // J_n by q-integration of ξ_M against the k-space kernels.
    for r in [1.0, 6.0] {
        for n in [3u32, 5] {
            let k_space = LinearStatistics::j_n(&ps, n, r, radius);
            let q_space = j_n_of(|q| ps.xi_smoothed(q, radius), f64::from(n), r);
            println!("J{n}({r}) = {k_space:.10e}, q-integral {q_space:.10e}");
            assert!((k_space / q_space - 1.0).abs() < 1e-7, "J{n}({r})");
        }
    }
    assert_eq!(LinearStatistics::sigma_sq(&ps, radius), sigma_sq);
}

/// The Zel'dovich displacement of the demo recipe (synth::ic at the spectrum's z = 0
/// normalisation) times `growth`, as a transformed field.
fn zeldovich_field(n: usize, box_size: f64, seed: u64, growth: f64) -> DisplacementField {
    let ps = PowerSpectrum::tau_cdm();
    let delta_k = gaussian_field_k(n, box_size, seed, |k| ps.power(k));
    let [sx, sy, sz] = displacement_from_density(&delta_k, n, box_size);
    let s: Vec<[f64; 3]> = (0..n * n * n)
        .map(|i| [sx[i], sy[i], sz[i]].map(|c| c * growth))
        .collect();
    DisplacementField::new(&s, n, box_size)
}

#[test]
fn a_plane_wave_has_all_its_power_in_one_shell() {
    // S = A k̂ sin(k·q) for k = (2, 1, 0)·2π/L: δ = −A|k| cos(k·q), mean δ² = A²k²/2, all of it
    // in the 24 modes of |n|² = 5 (two of them nonzero).
    let (n, box_size, amp) = (16, 10.0, 0.3);
    let kf = 2.0 * PI / box_size;
    let kv = [2.0 * kf, kf, 0.0];
    let kmag = (kv[0] * kv[0] + kv[1] * kv[1]).sqrt();
    let s: Vec<[f64; 3]> = (0..n * n * n)
        .map(|i| {
            let q = lattice_site(i, n, box_size);
            let phase = kv[0] * q[0] + kv[1] * q[1] + kv[2] * q[2];
            kv.map(|c| amp * c / kmag * phase.sin())
        })
        .collect();
    let ms = MeasuredSpectrum::from_displacement(&DisplacementField::new(&s, n, box_size));
    let variance = amp * amp * kmag * kmag / 2.0;
    let total_modes: usize = ms.shells().iter().map(|s| s.modes).sum();
    assert_eq!(total_modes, n * n * n - 1);
    for shell in ms.shells() {
        if (shell.k / kf).powi(2).round() == 5.0 {
            assert_eq!(shell.modes, 24);
            let expected = variance * box_size.powi(3) / 24.0;
            assert!((shell.power / expected - 1.0).abs() < 1e-12, "{shell:?}");
        } else {
            assert!(shell.power.abs() < 1e-20 * variance, "{shell:?}");
        }
    }
    let radius = 0.7;
    let w2 = tophat_window(kmag * radius).powi(2);
    assert!((ms.sigma_sq(0.0) / variance - 1.0).abs() < 1e-12);
    for r in [0.0, 0.4, 2.5] {
        let xi = ms.xi(r, radius);
        assert!(
            (xi - variance * w2 * sinc(kmag * r)).abs() < 1e-12 * variance,
            "ξ({r})"
        );
        for order in [3u32, 5] {
            let j = ms.j_n(order, r, radius);
            let expected = variance * w2 * j_n_kernel(order, kmag * r);
            assert!((j - expected).abs() < 1e-12 * variance, "J{order}({r})");
        }
    }
    assert!(ms.sigma_sq(-1.0).is_nan() && ms.j_n(3, -1.0, 1.0).is_nan());
}

/// σ_M² and ξ_M(r) expected on the grid, (1/V) Σ P(k) W² sinc over the modes the initial
/// conditions fill (k ≠ 0, no Nyquist component), and the cosmic-variance sigma: |δ_k|² is
/// exponential with mean ∝ P, so over the independent half of k-space
/// Var = Σ_half (2c P)² = 2 Σ_all (c P)² for a coefficient c per mode.
fn grid_expectation(
    ps: &PowerSpectrum,
    n: usize,
    box_size: f64,
    radius: f64,
    r: f64,
) -> (f64, f64) {
    let kf = 2.0 * PI / box_size;
    let volume = box_size.powi(3);
    let (mut sum, mut var) = (0.0, 0.0);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if [i, j, k].contains(&(n / 2)) || (i, j, k) == (0, 0, 0) {
                    continue;
                }
                let f = [i, j, k].map(|x| frequency(x, n) as f64);
                let kk = kf * (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
                let c = ps.power(kk) * tophat_window(kk * radius).powi(2) * sinc(kk * r) / volume;
                sum += c;
                var += 2.0 * c * c;
            }
        }
    }
    (sum, var.sqrt())
}

#[test]
fn measured_spectrum_of_zeldovich_ics_matches_its_input() {
    let ps = PowerSpectrum::tau_cdm();
    let growth = Cosmology::einstein_de_sitter(0.5).growth(1.0 / 51.0);
    for box_size in [DEMO_BOX, 2.0 * DEMO_BOX] {
        let n = DEMO_N;
        let field = zeldovich_field(n, box_size, DEMO_SEED, growth);
        // Measured at z = 50, scaled to z = 0.
        let ms = MeasuredSpectrum::from_displacement(&field).scaled(1.0 / (growth * growth));
        let kf = 2.0 * PI / box_size;

        // (a) Below Nyquist every shell's mean is P(k) within its Rayleigh scatter: the mean of
        // M/2 independent exponentials has relative sigma 1/√(M/2).
        let (mut z2, mut pooled, mut weight, mut count) = (0.0, 0.0, 0.0, 0usize);
        for s in ms.shells() {
            if s.k >= kf * (n / 2) as f64 {
                break;
            }
            let independent = s.modes as f64 / 2.0;
            let dev = s.power / ps.power(s.k) - 1.0;
            z2 += dev * dev * independent;
            pooled += dev * independent;
            weight += independent;
            count += 1;
        }
        let (mean_z2, pooled_z) = (z2 / count as f64, pooled / weight.sqrt());
        println!(
            "L = {box_size}: {count} shells, mean z² = {mean_z2:.3}, pooled z = {pooled_z:.2}"
        );
        assert!((0.85..1.15).contains(&mean_z2), "{mean_z2}");
        assert!(pooled_z.abs() < 4.0, "{pooled_z}");

        // (b) σ_M and ξ_M against the grid-discrete expectation, within cosmic variance.
        let radius = halo_radius(box_size / n as f64);
        println!("R = {radius:.4} Mpc/h: measured, grid-discrete expected ± CV sigma, continuous");
        for r in [0.0, 1.0, 3.0, 6.0] {
            let measured = ms.xi(r, radius);
            let (expected, sigma) = grid_expectation(&ps, n, box_size, radius, r);
            let continuous = ps.xi_smoothed(r, radius);
            println!(
                "  ξ_M({r}) = {measured:.5} | {expected:.5} ± {sigma:.5} ({:+.2}σ) | {:.5}",
                (measured - expected) / sigma,
                continuous
            );
            assert!((measured - expected).abs() < 4.0 * sigma, "ξ_M({r})");
            // The shells sum exactly what the mode sum does, J_n included.
            for order in [3u32, 5] {
                let j = ms.j_n(order, r, radius);
                let q_int = j_n_of(|q| ms.xi(q, radius), f64::from(order), r);
                assert!(
                    (j - q_int).abs() < 1e-9 * ms.sigma_sq(radius),
                    "J{order}({r})"
                );
            }
        }
        assert_eq!(ms.sigma_sq(radius), ms.xi(0.0, radius));
        // What the grid misses of the continuous integral: k below the fundamental and above
        // Nyquist (the rest is the discreteness of the k lattice at small k).
        let k_ny = kf * (n / 2) as f64;
        for r in [0.0, 3.0] {
            let low = brute_force(&ps, radius, r, |k| if k < kf { sinc(k * r) } else { 0.0 });
            let high = brute_force(&ps, radius, r, |k| if k > k_ny { sinc(k * r) } else { 0.0 });
            println!("  ξ_M({r}) continuous: {low:.5} from k < k_f, {high:.5} from k > k_Ny");
        }
        println!(
            "  σ_M: measured {:.4}, grid {:.4}, continuous {:.4}",
            ms.sigma_sq(radius).sqrt(),
            grid_expectation(&ps, n, box_size, radius, 0.0).0.sqrt(),
            ps.sigma_tophat(radius)
        );
    }
}

#[test]
fn measured_spectrum_is_linear_and_thread_independent() {
    let (n, box_size) = (32, 20.0);
    let unit = zeldovich_field(n, box_size, 3, 1.0);
    let small = zeldovich_field(n, box_size, 3, 0.02);
    let a = MeasuredSpectrum::from_displacement(&unit);
    let b = MeasuredSpectrum::from_displacement(&small).scaled(1.0 / (0.02 * 0.02));
    // Shells holding only Nyquist modes are zero up to rounding: compare on the largest scale.
    let top = a.shells().iter().map(|s| s.power).fold(0.0, f64::max);
    for (x, y) in a.shells().iter().zip(b.shells()) {
        assert_eq!((x.k, x.modes), (y.k, y.modes));
        assert!((x.power - y.power).abs() <= 1e-12 * top, "{x:?} vs {y:?}");
    }
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| MeasuredSpectrum::from_displacement(&unit))
    };
    assert_eq!(on(1), a);
    assert_eq!(on(3), a);
    assert_eq!(a.box_size(), box_size);
}

#[test]
fn model_points_evaluate_both_sources() {
    let ps = PowerSpectrum::tau_cdm();
    let radius = 1.0;
    let points = model_points(&ps, &[0.0, 1.0, 3.0], radius);
    assert_eq!(points.len(), 3);
    let s2 = ps.sigma_sq_tophat(radius);
    assert!((points[0].xi - s2).abs() < 1e-12 * s2 && (points[0].j5 - s2).abs() < 1e-12 * s2);
    assert!((points[0].catelan_porciani - 11.0 / 30.0).abs() < 1e-10);
    assert!((points[0].catelan_porciani_printed - 0.2).abs() < 1e-10);
    assert!((points[0].lee_pen - 1.0 / 6.0).abs() < 1e-10);
    let p = points[2];
    assert_eq!(p.r, 3.0);
    assert_eq!(p.xi, ps.xi_smoothed(3.0, radius));
    assert_eq!(p.j3, ps.j_n(3, 3.0, radius));
    assert_eq!(p.catelan_porciani, catelan_porciani(p.xi, p.j3, p.j5, s2));
    assert_eq!(p.lee_pen, lee_pen(p.xi, s2));

    let ms = MeasuredSpectrum::from_displacement(&zeldovich_field(16, 20.0, 1, 1.0));
    let measured = model_points(&ms, &[2.0], radius);
    assert_eq!(measured[0].xi, ms.xi(2.0, radius));
    assert!(measured[0].catelan_porciani > 0.0);
}

#[test]
fn fitted_amplitudes_and_their_bounds() {
    let shape = 0.3;
    let f = fit_amplitude(0.05, 0.01, shape);
    let a = f.a.unwrap();
    assert!((a * a * shape - 0.05).abs() < 1e-16);
    assert!((f.a_low.unwrap() - (0.04f64 / shape).sqrt()).abs() < 1e-15);
    assert!((f.a_high.unwrap() - (0.06f64 / shape).sqrt()).abs() < 1e-15);
    // √ is concave: the range is asymmetric, longer below, as the paper's +0.03 −0.04.
    assert!(a - f.a_low.unwrap() > f.a_high.unwrap() - a);
    // A lower bound that crosses zero is 0.
    let f = fit_amplitude(0.005, 0.01, shape);
    assert!(f.a.is_some());
    assert_eq!(f.a_low, Some(0.0));
    // No detection: no a, only the upper bound (if η₂ + error > 0).
    let f = fit_amplitude(-0.003, 0.01, shape);
    assert_eq!((f.a, f.a_low), (None, None));
    assert!((f.a_high.unwrap() - (0.007f64 / shape).sqrt()).abs() < 1e-15);
    let none = fit_amplitude(-0.02, 0.01, shape);
    assert_eq!((none.a, none.a_low, none.a_high), (None, None, None));
    assert_eq!(fit_amplitude(0.0, 0.0, shape).a, None);
    // Invalid input gives None, never a panic.
    for (eta2, shape) in [
        (f64::NAN, 0.3),
        (0.05, f64::NAN),
        (0.05, 0.0),
        (0.05, -1.0),
        (0.05, f64::INFINITY),
        (f64::INFINITY, 0.3),
    ] {
        let f = fit_amplitude(eta2, 0.01, shape);
        assert_eq!(
            (f.a, f.a_low, f.a_high),
            (None, None, None),
            "{eta2}, {shape}"
        );
    }
    for error in [f64::NAN, -0.01, f64::INFINITY] {
        let f = fit_amplitude(0.05, error, shape);
        assert!(f.a.is_some());
        assert_eq!((f.a_low, f.a_high), (None, None), "{error}");
    }
}
