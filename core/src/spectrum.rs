//! Linear CDM power spectra and the statistics derived from them.
//!
//! Conventions: k in h/Mpc, P(k) in (Mpc/h)³ at z = 0 (linear), with
//! σ²(R) = (1/2π²) ∫ k² P(k) W²(kR) dk for the top-hat window W(x) = 3 (sin x − x cos x)/x³.
//!
//! # Method
//! Every statistic here is (1/2π²) ∫ k² P(k) W²(kR) K(k r) dk for a kernel K (1 for σ², the
//! sinc function j₀ for ξ_M, the volume-averaged sinc [`j_n_kernel`] for J_n). The integral is
//! a composite 32-point Gauss–Legendre rule on panels that are logarithmic at small k
//! (Δln k = 0.9, following the transfer function) and no wider than eight periods of the fastest
//! oscillation of W²(kR)K(kr), 2π/(r + 2R), at large k. It starts where the integrand has
//! fallen by 10⁻¹⁰ below its rise (the omitted piece is added analytically) and stops when a
//! bound on the remaining tail is below 10⁻¹² σ²(R). Accuracy is ~1e-11 relative to σ²(R).

use std::f64::consts::PI;
use std::ops::RangeInclusive;
use std::sync::OnceLock;

use thiserror::Error;

use crate::numerics::{QuadOptions, gauss_legendre, integrate_with};

/// Impossible spectrum parameters.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SpectrumError {
    /// A parameter is out of its range.
    #[error("invalid power spectrum: {0}")]
    Invalid(String),
}

/// The shape parameter Γ a job or a simulation may state: Γ ≈ Ω_m h is 0.1–0.5 for every
/// CDM model (1 for Einstein–de Sitter with h = 1), and these bounds leave a wide margin.
pub const GAMMA_RANGE: RangeInclusive<f64> = 0.01..=2.0;

/// The primordial index n a job or a simulation may state. σ(R) converges only for
/// −3 < n < 5, but the cost of the normalization grows steeply with n (each unit of n makes
/// the small-scale tail fall a power of k slower: 0.03 s at n = 2, 0.6 s at 2.5, 6 s at 3.5,
/// 7–37 s at 4.1), and as n → −3 the integral's starting point underflows (n = −2.99 fails).
/// [−2.5, 2] holds the scale-free runs of the literature and every CDM-like tilt.
pub const N_RANGE: RangeInclusive<f64> = -2.5..=2.0;

/// The σ8 a job or a simulation may state: from barely non-linear to far beyond any model.
pub const SIGMA8_RANGE: RangeInclusive<f64> = 0.1..=3.0;

/// The CDM transfer-function fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transfer {
    /// Bardeen, Bond, Kaiser & Szalay (1986), eq. G3, with q = k/Γ.
    Bbks,
    /// Efstathiou, Bond & White (1992): [1 + (ak + (bk)^1.5 + (ck)²)^ν]^(−1/ν),
    /// a = 6.4/Γ, b = 3.0/Γ, c = 1.7/Γ Mpc/h, ν = 1.13.
    Ebw,
}

impl Transfer {
    /// T(k) for shape parameter Γ (k in h/Mpc): 1 at k = 0, decreasing to 0; NaN for k < 0.
    pub fn eval(self, k: f64, gamma: f64) -> f64 {
        if k.is_nan() || k < 0.0 {
            return f64::NAN;
        }
        if k == 0.0 {
            return 1.0;
        }
        if k.is_infinite() {
            return 0.0;
        }
        match self {
            Transfer::Bbks => {
                let q = k / gamma;
                let x = 2.34 * q;
                let poly =
                    1.0 + 3.89 * q + (16.1 * q).powi(2) + (5.46 * q).powi(3) + (6.71 * q).powi(4);
                x.ln_1p() / x / poly.sqrt().sqrt()
            }
            Transfer::Ebw => {
                const NU: f64 = 1.13;
                let (a, b, c) = (6.4 / gamma, 3.0 / gamma, 1.7 / gamma);
                let bk = b * k;
                let u = a * k + bk * bk.sqrt() + (c * k).powi(2);
                (1.0 + u.powf(NU)).powf(-1.0 / NU)
            }
        }
    }
}

/// A normalised linear power spectrum P(k) = A kⁿ T²(k).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PowerSpectrum {
    /// Transfer-function fit.
    pub transfer: Transfer,
    /// Shape parameter Γ.
    pub gamma: f64,
    /// Primordial spectral index n.
    pub n: f64,
    /// σ8, the rms linear overdensity in top-hat spheres of 8 Mpc/h at z = 0.
    pub sigma8: f64,
    /// The amplitude A that realises `sigma8`.
    pub amplitude: f64,
}

/// Σ_m (−1)^m n x^{2m} / ((2m+1)! (n+2m)), the Taylor series of [`j_n_kernel`].
fn kernel_series(n: f64, x: f64) -> f64 {
    let x2 = x * x;
    let mut term = 1.0; // (−1)^m x^{2m}/(2m+1)!
    let mut sum = 0.0;
    for m in 0..200 {
        let mf = m as f64;
        let add = term * n / (n + 2.0 * mf);
        sum += add;
        if add.abs() <= 1e-17 * sum.abs() {
            break;
        }
        term *= -x2 / ((2.0 * mf + 2.0) * (2.0 * mf + 3.0));
    }
    sum
}

/// The top-hat window in Fourier space, W(x) = 3 (sin x − x cos x)/x³, accurate at small x
/// (Taylor series for |x| < 2, where the closed form cancels). W is even, W(0) = 1.
pub fn tophat_window(x: f64) -> f64 {
    let x = x.abs();
    if x < 2.0 {
        return kernel_series(3.0, x);
    }
    let (s, c) = x.sin_cos();
    3.0 * (s - x * c) / (x * x * x)
}

/// The spherical Bessel function j₀(x) = sin x / x (series near 0).
pub fn sinc(x: f64) -> f64 {
    let x = x.abs();
    if x < 1e-3 {
        let x2 = x * x;
        return 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0);
    }
    x.sin() / x
}

/// The kernel of J_n: K_n(x) = n x⁻ⁿ ∫₀ˣ u^{n−1} j₀(u) du, so that, for
/// ξ(q) = (1/2π²)∫k²P j₀(kq)dk, J_n(r) = n r⁻ⁿ ∫₀ʳ q^{n−1} ξ(q) dq = (1/2π²)∫ k² P K_n(kr) dk.
/// K_n(0) = 1, |K_n| ≤ 1; K_3 is the top-hat window [`tophat_window`], and
/// K_5(x) = 5 (−x³ cos x + 3x² sin x + 6x cos x − 6 sin x)/x⁵.
///
/// For n ≥ 2 the closed form comes from the recursion S_m = −x^m cos x + m C_{m−1},
/// C_m = x^m sin x − m S_{m−1} (S_m = ∫₀ˣ u^m sin u du, C_m = ∫₀ˣ u^m cos u du,
/// K_n = n S_{n−2}/xⁿ), with the Taylor series for x < 1 + n/2 where the recursion cancels.
/// n = 1 (K_1 = Si(x)/x) is integrated numerically; n = 0 gives NaN.
pub fn j_n_kernel(n: u32, x: f64) -> f64 {
    let x = x.abs();
    let nf = f64::from(n);
    if n == 0 || x.is_nan() {
        return f64::NAN;
    }
    if x.is_infinite() {
        return 0.0;
    }
    if n == 3 {
        return tophat_window(x);
    }
    if x < 1.0 + 0.5 * nf {
        return kernel_series(nf, x);
    }
    if n == 1 {
        let opts = QuadOptions {
            abs_tol: 1e-16,
            rel_tol: 1e-13,
            max_intervals: 2000,
        };
        return integrate_with(|t| sinc(x * t), 0.0, 1.0, &opts).value;
    }
    let (s, c) = x.sin_cos();
    let (mut sm, mut cm) = (1.0 - c, s); // S_0, C_0
    let mut xm = 1.0; // x^m
    for m in 1..=(n - 2) {
        let mf = f64::from(m);
        xm *= x;
        let s_new = -xm * c + mf * cm;
        let c_new = xm * s - mf * sm;
        sm = s_new;
        cm = c_new;
    }
    nf * sm / x.powi(n as i32)
}

/// J_n(r) = n r⁻ⁿ ∫₀ʳ qⁿ⁻¹ ξ(q) dq for any correlation function `xi` (a closure of q), by
/// adaptive quadrature in u = √(q/r), which also tames integrable power-law singularities of
/// ξ at q = 0 (ξ ∝ q^−γ with γ < n). Relative accuracy ~1e-10. J_n(0) = ξ(0). NaN for n ≤ 0,
/// r < 0 or non-finite arguments.
pub fn j_n_of(xi: impl Fn(f64) -> f64, n: f64, r: f64) -> f64 {
    if !(n.is_finite() && r.is_finite()) || n <= 0.0 || r < 0.0 {
        return f64::NAN;
    }
    if r == 0.0 {
        return xi(0.0);
    }
    // n ∫₀¹ t^{n−1} ξ(rt) dt with t = u².
    let opts = QuadOptions {
        abs_tol: 0.0,
        rel_tol: 1e-11,
        max_intervals: 4000,
    };
    let f = |u: f64| 2.0 * n * u.powf(2.0 * n - 1.0) * xi(r * u * u);
    integrate_with(f, 0.0, 1.0, &opts).value
}

/// The 32-point Gauss–Legendre rule on [−1, 1], computed once.
fn gl32() -> &'static (Vec<f64>, Vec<f64>) {
    static RULE: OnceLock<(Vec<f64>, Vec<f64>)> = OnceLock::new();
    RULE.get_or_init(|| gauss_legendre(32))
}

impl PowerSpectrum {
    /// The first parameter outside the range a job or a simulation may state
    /// ([`GAMMA_RANGE`], [`N_RANGE`], [`SIGMA8_RANGE`]; NaN and infinities are outside), as its
    /// name (`gamma`, `n` or `sigma8`) and what is wrong. Inside them [`PowerSpectrum::normalized`]
    /// succeeds for either transfer function in well under a second, so a request handler can
    /// check a spectrum by this alone and leave the normalization to the job.
    pub fn out_of_range(gamma: f64, n: f64, sigma8: f64) -> Option<(&'static str, String)> {
        crate::numerics::first_out_of_range([
            ("gamma", gamma, GAMMA_RANGE),
            ("n", n, N_RANGE),
            ("sigma8", sigma8, SIGMA8_RANGE),
        ])
    }

    /// A spectrum normalised to σ(8 Mpc/h) = `sigma8`.
    ///
    /// # Errors
    /// When Γ ≤ 0, σ8 ≤ 0 or a parameter is not finite, or n is outside (−3, 5), where σ(R)
    /// diverges for a CDM transfer function.
    pub fn normalized(
        transfer: Transfer,
        gamma: f64,
        n: f64,
        sigma8: f64,
    ) -> Result<Self, SpectrumError> {
        if !(gamma.is_finite() && n.is_finite() && sigma8.is_finite()) {
            return Err(SpectrumError::Invalid(format!(
                "parameters must be finite (Γ = {gamma}, n = {n}, σ8 = {sigma8})"
            )));
        }
        if gamma <= 0.0 {
            return Err(SpectrumError::Invalid(format!(
                "Γ = {gamma} must be positive"
            )));
        }
        if sigma8 <= 0.0 {
            return Err(SpectrumError::Invalid(format!(
                "σ8 = {sigma8} must be positive"
            )));
        }
        if n <= -3.0 || n >= 5.0 {
            return Err(SpectrumError::Invalid(format!(
                "n = {n} must lie in (−3, 5) for σ(R) to converge"
            )));
        }
        let unit = Self {
            transfer,
            gamma,
            n,
            sigma8,
            amplitude: 1.0,
        };
        let s2 = unit.sigma_sq_tophat(8.0);
        if !(s2.is_finite() && s2 > 0.0) {
            return Err(SpectrumError::Invalid(format!(
                "σ²(8) = {s2} for unit amplitude"
            )));
        }
        Ok(Self {
            amplitude: sigma8 * sigma8 / s2,
            ..unit
        })
    }

    /// The paper's τCDM spectrum: EBW, Γ = 0.21, n = 1, σ8 = 0.51.
    pub fn tau_cdm() -> Self {
        Self::normalized(Transfer::Ebw, 0.21, 1.0, 0.51).expect("valid parameters")
    }

    /// The transfer function T(k).
    pub fn transfer_fn(&self, k: f64) -> f64 {
        self.transfer.eval(k, self.gamma)
    }

    /// kⁿ T²(k), the spectrum at unit amplitude (k > 0).
    fn shape(&self, k: f64) -> f64 {
        let t = self.transfer_fn(k);
        let kn = if self.n == 1.0 { k } else { k.powf(self.n) };
        kn * t * t
    }

    /// P(k) in (Mpc/h)³ at z = 0; zero for k ≤ 0.
    pub fn power(&self, k: f64) -> f64 {
        if k.is_nan() {
            return f64::NAN;
        }
        if k <= 0.0 {
            return 0.0;
        }
        self.amplitude * self.shape(k)
    }

    /// (1/2π²) ∫ k² P(k) W²(kR) K(k) dk on the panel scheme of the module docs. `r_osc` is the
    /// oscillation scale of the kernel (r for j₀(kr)), `kernel_env` a bound on |K(k)|. NaN
    /// for R ≤ 0.
    fn smoothed_integral(
        &self,
        smoothing_r: f64,
        r_osc: f64,
        kernel: impl Fn(f64) -> f64,
        kernel_env: impl Fn(f64) -> f64,
    ) -> f64 {
        let big_r = smoothing_r;
        if !(big_r.is_finite() && big_r > 0.0 && r_osc.is_finite() && r_osc >= 0.0) {
            return f64::NAN;
        }
        let (nodes, weights) = gl32();
        let n = self.n;
        // Below k_ref the integrand rises as k^{n+2}; start where it is 1e-10 of that scale.
        let k_ref = (0.1 * self.gamma).min(1.0 / big_r);
        let k_lo = k_ref * 10f64.powf(-10.0 / (n + 3.0));
        // ∫₀^{k_lo} k^{2+n} dk, with T ≈ W ≈ 1 there.
        let head = k_lo.powf(n + 3.0) / (n + 3.0);
        let mut sum = head * kernel(k_lo);
        let mut sig = head;
        // A 32-point rule integrates eight periods of a sinusoid, or a factor e^0.9 in k of the
        // transfer function (whose nearest complex singularities lie at k ≈ ±0.06iΓ), to
        // far below rounding.
        let h_log = 0.9f64.exp_m1();
        let h_lin = 8.0 * 2.0 * PI / (r_osc + 2.0 * big_r);
        let integrand = |k: f64| {
            let w = tophat_window(k * big_r);
            k * k * self.shape(k) * w * w
        };
        let envelope = |k: f64| {
            let x = k * big_r;
            let w = (3.0 * (1.0 + x) / (x * x * x)).min(1.0);
            k * k * self.shape(k) * w * w * kernel_env(k)
        };
        let mut k = k_lo;
        let mut env_prev = f64::NAN;
        for _ in 0..2_000_000 {
            let k_next = k + (k * h_log).min(h_lin);
            let (mid, half) = (0.5 * (k + k_next), 0.5 * (k_next - k));
            for (x, w) in nodes.iter().zip(weights) {
                let kk = mid + half * x;
                let f = w * half * integrand(kk);
                sum += f * kernel(kk);
                sig += f;
            }
            // Past the window's main lobe the envelope is a power law k^−m whose slope only
            // steepens (T → k^−2 makes m = 6 − n at large k), so once m > 1.5 the remainder is
            // at most k·envelope(k)/(m − 1).
            let env = envelope(k_next);
            let m = -(env / env_prev).ln() / (k_next / k).ln();
            k = k_next;
            env_prev = env;
            if k * big_r > 4.0 && m > 1.5 && k * env / (m - 1.0) < 1e-12 * sig {
                break;
            }
            if !sum.is_finite() {
                return f64::NAN;
            }
        }
        self.amplitude * sum / (2.0 * PI * PI)
    }

    /// σ²(R): the variance of the linear density at z = 0 in top-hat spheres of radius R
    /// (Mpc/h). NaN for R ≤ 0 (σ diverges as R → 0 for CDM).
    pub fn sigma_sq_tophat(&self, r: f64) -> f64 {
        self.smoothed_integral(r, 0.0, |_| 1.0, |_| 1.0)
    }

    /// σ(R): rms linear overdensity at z = 0 in top-hat spheres of radius R (Mpc/h).
    /// NaN for R ≤ 0.
    pub fn sigma_tophat(&self, r: f64) -> f64 {
        self.sigma_sq_tophat(r).sqrt()
    }

    /// ξ_M(r): the correlation function at separation r of the linear field smoothed with a
    /// top-hat of radius `smoothing_r` (both Mpc/h), (1/2π²) ∫ k² P W²(kR) sin(kr)/(kr) dk.
    /// ξ_M(0) = σ²(R). Even in r; NaN for R ≤ 0. Absolute accuracy ~1e-11 σ²(R).
    pub fn xi_smoothed(&self, r: f64, smoothing_r: f64) -> f64 {
        let r = r.abs();
        self.smoothed_integral(
            smoothing_r,
            r,
            |k| sinc(k * r),
            |k| (1.0 / (k * r)).min(1.0),
        )
    }

    /// J_n(r) = n r⁻ⁿ ∫₀ʳ qⁿ⁻¹ ξ_M(q) dq for the top-hat smoothed field (n = 3, 5 in the η₂(r)
    /// model of Catelan & Porciani 2001, eq. 20, used in Porciani, Dekel & Hoffman 2002 §8).
    ///
    /// The q-integral is done analytically inside the k-integral, J_n = (1/2π²)∫k²PW²K_n(kr)dk
    /// with the kernel [`j_n_kernel`] (K_3 = W); n = 1 falls back to [`j_n_of`] on
    /// [`PowerSpectrum::xi_smoothed`] (slow). J_n(0) = σ²(R); NaN for n = 0, r < 0 or R ≤ 0.
    pub fn j_n(&self, n: u32, r: f64, smoothing_r: f64) -> f64 {
        if n == 0 || r.is_nan() || r < 0.0 {
            return f64::NAN;
        }
        if n == 1 {
            return j_n_of(|q| self.xi_smoothed(q, smoothing_r), 1.0, r);
        }
        let nf = f64::from(n);
        let env = move |k: f64| {
            let x = k * r;
            (nf * (1.0 + nf / x) / (x * x)).min(1.0)
        };
        if n == 3 {
            return self.smoothed_integral(smoothing_r, r, |k| tophat_window(k * r), env);
        }
        self.smoothed_integral(smoothing_r, r, |k| j_n_kernel(n, k * r), env)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalization_is_fast_at_every_corner_of_the_ranges() {
        // A request handler checks a spectrum by the ranges alone, so the job's normalization
        // must stay cheap inside them (n = 4.1 once took 7–37 s). ~0.1 s in all in release.
        let started = std::time::Instant::now();
        for transfer in [Transfer::Ebw, Transfer::Bbks] {
            for gamma in [*GAMMA_RANGE.start(), *GAMMA_RANGE.end()] {
                for n in [*N_RANGE.start(), *N_RANGE.end()] {
                    for sigma8 in [*SIGMA8_RANGE.start(), *SIGMA8_RANGE.end()] {
                        assert_eq!(PowerSpectrum::out_of_range(gamma, n, sigma8), None);
                        let p = PowerSpectrum::normalized(transfer, gamma, n, sigma8).unwrap();
                        let s8 = p.sigma_tophat(8.0);
                        assert!((s8 / sigma8 - 1.0).abs() < 1e-9, "{p:?}: σ8 = {s8}");
                    }
                }
            }
        }
        let took = started.elapsed().as_secs_f64();
        assert!(took < 10.0, "{took} s");
        // Just outside, the offending parameter is named.
        let name = |g, n, s| PowerSpectrum::out_of_range(g, n, s).map(|(name, _)| name);
        assert_eq!(name(0.21, 4.1, 0.8), Some("n"));
        assert_eq!(name(0.21, f64::NAN, 0.8), Some("n"));
        assert_eq!(name(0.0, 1.0, 0.8), Some("gamma"));
        assert_eq!(name(0.21, 1.0, 5e-324), Some("sigma8"));
    }

    #[test]
    fn kernels_series_and_closed_forms_agree() {
        // Across the switch between series and closed form, and against the explicit K_5.
        for x in [
            1e-8f64, 1e-3, 0.3, 1.0, 1.999, 2.0, 2.001, 3.49, 3.51, 7.0, 50.0,
        ] {
            let closed3 = 3.0 * (x.sin() - x * x.cos()) / x.powi(3);
            let series3 = kernel_series(3.0, x);
            let k5 = 5.0
                * (-x.powi(3) * x.cos() + 3.0 * x * x * x.sin() + 6.0 * x * x.cos()
                    - 6.0 * x.sin())
                / x.powi(5);
            if x > 0.5 {
                assert!((tophat_window(x) - closed3).abs() < 1e-14, "W({x})");
                assert!((j_n_kernel(5, x) - k5).abs() < 1e-13, "K5({x})");
            }
            if x < 4.0 {
                assert!((tophat_window(x) - series3).abs() < 1e-14, "W series({x})");
            }
            assert_eq!(j_n_kernel(3, x), tophat_window(x));
        }
        assert_eq!(tophat_window(0.0), 1.0);
        assert_eq!(j_n_kernel(4, 0.0), 1.0);
        assert!(j_n_kernel(0, 1.0).is_nan());
        // K_2 = 2(1 − cos x)/x².
        for x in [2.5f64, 10.0] {
            assert!((j_n_kernel(2, x) - 2.0 * (1.0 - x.cos()) / (x * x)).abs() < 1e-14);
        }
    }
}
