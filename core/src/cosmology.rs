//! Friedmann–Robertson–Walker cosmology with matter, a cosmological constant and curvature:
//! expansion history, linear growth and spherical collapse.
//!
//! Time is measured in Gyr or in units of the present age t0; the Hubble rate in km/s per Mpc/h.
//!
//! # Method
//! With E²(a) = Ω_m a⁻³ + Ω_k a⁻² + Ω_Λ and g(a) = a³E²(a) = Ω_m + Ω_k a + Ω_Λ a³:
//! - cosmic time t(a) = ∫₀ᵃ da′/(a′H) = (2/H0) ∫₀^√a x² dx/√g(x²) (substituting a = x²
//!   makes the integrand analytic at a = 0);
//! - the growing mode is Heath's (1977) integral D(a) ∝ E(a) ∫₀ᵃ da′/(a′E)³, valid for matter,
//!   curvature and Λ (no dark-energy perturbations), normalised to D(1) = 1;
//! - spherical collapse follows a shell R(t) obeying R̈ = −GM/R² + (Λ/3)R through its energy
//!   integral (see [`Cosmology::delta_turnaround`]), so turnaround times are one quadrature.
//!
//! Einstein–de Sitter (Ω_m = 1, Ω_Λ = 0 exactly) uses closed forms: t = (2/3) a^{3/2}/H0,
//! D = a, f = 1, δ_ta = (3/20)(6π)^{2/3}, δ_c = (3/5)(3π/2)^{2/3}.
//!
//! Methods assume a model that passed [`Cosmology::new`] (the fields are public, so a literal
//! can bypass it); out-of-domain arguments give NaN (or `None`) rather than panicking.
//! Relative accuracy is ~1e-12 for times and growth, ~1e-10 for spherical-collapse thresholds.

use std::ops::RangeInclusive;

use thiserror::Error;

use crate::numerics::{QuadOptions, brent, integrate_with};
use crate::units::HUBBLE_TIME_GYR_H;

/// Impossible cosmological parameters.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CosmologyError {
    /// A parameter is out of its physical range.
    #[error("invalid cosmology: {0}")]
    Invalid(String),
}

/// A matter + Λ + curvature Friedmann model (radiation neglected).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cosmology {
    /// Matter density parameter today.
    pub omega_m: f64,
    /// Cosmological-constant density parameter today.
    pub omega_lambda: f64,
    /// Dimensionless Hubble parameter, H0 = 100 h km/s/Mpc.
    pub h: f64,
}

/// The Ω_m a job or a simulation may state. Every matter-only N-body universe lies well
/// inside; the expansion, growth and collapse routines are checked at every corner of the
/// three ranges ([`Cosmology::out_of_range`]).
pub const OMEGA_M_RANGE: RangeInclusive<f64> = 0.01..=2.0;

/// The Ω_Λ a job or a simulation may state: up to strongly Λ-dominated, down to a negative Λ
/// of order the critical density (such models recollapse, after today at the least).
pub const OMEGA_LAMBDA_RANGE: RangeInclusive<f64> = -1.0..=2.0;

/// The h a job or a simulation may state: a factor of several around every measured value,
/// and the h = 1 of runs in h-scaled units.
pub const H_RANGE: RangeInclusive<f64> = 0.1..=2.0;

/// Linear overdensity at turnaround in Einstein–de Sitter, (3/20)(6π)^{2/3}.
pub const DELTA_TURNAROUND_EDS: f64 = 1.062_409_652_400_136_3;

/// Linear overdensity at collapse in Einstein–de Sitter, (3/5)(3π/2)^{2/3}.
pub const DELTA_COLLAPSE_EDS: f64 = 1.686_470_199_841_145_5;

/// Relative tolerance of the internal quadratures (at the rounding floor of GK15).
const QUAD_RTOL: f64 = 1e-13;

/// Largest scale factor searched when inverting t(a) or D(a).
const A_SEARCH_MAX: f64 = 1e15;

fn quad<F: FnMut(f64) -> f64>(f: F, a: f64, b: f64) -> f64 {
    let opts = QuadOptions {
        abs_tol: 0.0,
        rel_tol: QUAD_RTOL,
        max_intervals: 500,
    };
    integrate_with(f, a, b, &opts).value
}

/// Root of a monotone `f` in ln a, given a starting guess: the bracket is widened by factors
/// of 2 (down to `lo_min`, up to `hi_max`) until it changes sign. `None` if it never does.
fn solve_in_log<F: FnMut(f64) -> f64>(
    mut f: F,
    guess: f64,
    lo_min: f64,
    hi_max: f64,
) -> Option<f64> {
    let (mut lo, mut hi) = (guess, guess);
    let f0 = f(guess);
    if f0.is_nan() {
        return None;
    }
    let (mut flo, mut fhi) = (f0, f0);
    for _ in 0..2200 {
        if flo <= 0.0 {
            break;
        }
        lo = (lo * 0.5).max(lo_min);
        flo = f(lo);
        if flo.is_nan() || (lo <= lo_min && flo > 0.0) {
            return None;
        }
    }
    for _ in 0..2200 {
        if fhi >= 0.0 {
            break;
        }
        hi = (hi * 2.0).min(hi_max);
        fhi = f(hi);
        if fhi.is_nan() || (hi >= hi_max && fhi < 0.0) {
            return None;
        }
    }
    if !(flo <= 0.0 && fhi >= 0.0) {
        return None;
    }
    let root = brent(|s| f(s.exp()), lo.ln(), hi.ln(), 1e-15, 200).ok()?;
    Some(root.exp())
}

impl Cosmology {
    /// A validated model.
    ///
    /// # Errors
    /// When Ω_m ≤ 0, h ≤ 0, a parameter is not finite, or the model does not expand
    /// monotonically from a = 0 to a = 1 (it would recollapse or bounce), i.e. unless
    /// E²(a) > 0 for all a in (0, 1]. Models that recollapse after today are accepted.
    pub fn new(omega_m: f64, omega_lambda: f64, h: f64) -> Result<Self, CosmologyError> {
        if !(omega_m.is_finite() && omega_lambda.is_finite() && h.is_finite()) {
            return Err(CosmologyError::Invalid(format!(
                "parameters must be finite (Ω_m = {omega_m}, Ω_Λ = {omega_lambda}, h = {h})"
            )));
        }
        if omega_m <= 0.0 {
            return Err(CosmologyError::Invalid(format!(
                "Ω_m = {omega_m} must be positive"
            )));
        }
        if h <= 0.0 {
            return Err(CosmologyError::Invalid(format!("h = {h} must be positive")));
        }
        let c = Self {
            omega_m,
            omega_lambda,
            h,
        };
        // g(0) = Ω_m > 0 and g(1) = 1; g can dip below zero in between only at the interior
        // minimum of a convex cubic (Ω_Λ > 0, Ω_k < 0).
        let ok = c.omega_k();
        if omega_lambda > 0.0 && ok < 0.0 {
            let a_min = (-ok / (3.0 * omega_lambda)).sqrt();
            if a_min < 1.0 && c.g(a_min) <= 0.0 {
                return Err(CosmologyError::Invalid(format!(
                    "Ω_m = {omega_m}, Ω_Λ = {omega_lambda} has H² ≤ 0 at a = {a_min:.4}: \
                     the model bounces instead of expanding from a = 0"
                )));
            }
        }
        Ok(c)
    }

    /// The first parameter outside the range a job or a simulation may state
    /// ([`OMEGA_M_RANGE`], [`OMEGA_LAMBDA_RANGE`], [`H_RANGE`]; NaN and infinities are
    /// outside), as its name (`omega_m`, `omega_lambda` or `h`) and what is wrong. [`Cosmology::new`]
    /// takes any physical model; these bounds keep stated values to ones the methods here
    /// are known to handle.
    pub fn out_of_range(omega_m: f64, omega_lambda: f64, h: f64) -> Option<(&'static str, String)> {
        crate::numerics::first_out_of_range([
            ("omega_m", omega_m, OMEGA_M_RANGE),
            ("omega_lambda", omega_lambda, OMEGA_LAMBDA_RANGE),
            ("h", h, H_RANGE),
        ])
    }

    /// Einstein–de Sitter: Ω_m = 1, Ω_Λ = 0.
    pub fn einstein_de_sitter(h: f64) -> Self {
        Self {
            omega_m: 1.0,
            omega_lambda: 0.0,
            h,
        }
    }

    /// Curvature density parameter Ω_k = 1 − Ω_m − Ω_Λ.
    pub fn omega_k(&self) -> f64 {
        1.0 - self.omega_m - self.omega_lambda
    }

    /// Whether this is exactly Einstein–de Sitter (closed forms apply).
    pub fn is_einstein_de_sitter(&self) -> bool {
        self.omega_m == 1.0 && self.omega_lambda == 0.0
    }

    /// g(a) = a³E²(a) = Ω_m + Ω_k a + Ω_Λ a³.
    fn g(&self, a: f64) -> f64 {
        self.omega_m + a * (self.omega_k() + self.omega_lambda * a * a)
    }

    /// Hubble time 1/H0 in Gyr.
    fn hubble_time_gyr(&self) -> f64 {
        HUBBLE_TIME_GYR_H / self.h
    }

    /// E(a) = H(a)/H0. NaN for a < 0 or past maximum expansion (E² < 0); +∞ at a = 0.
    pub fn e_of_a(&self, a: f64) -> f64 {
        if a.is_nan() || a < 0.0 {
            return f64::NAN;
        }
        (self.g(a) / (a * a * a)).sqrt()
    }

    /// H(a) in km/s per Mpc/h (so H0 = 100 km/s per Mpc/h for every h).
    pub fn hubble(&self, a: f64) -> f64 {
        crate::units::H0_KMS_PER_MPC_H * self.e_of_a(a)
    }

    /// The matter density parameter at a, Ω_m(a) = Ω_m a⁻³/E²(a).
    pub fn omega_m_at(&self, a: f64) -> f64 {
        if a.is_nan() || a < 0.0 {
            return f64::NAN;
        }
        self.omega_m / self.g(a)
    }

    /// The scale factor of maximum expansion for a model that recollapses in the future
    /// (first root of E² beyond a = 1); `None` if it expands for ever.
    pub fn max_scale_factor(&self) -> Option<f64> {
        let (ok, ol) = (self.omega_k(), self.omega_lambda);
        let g = |a: f64| self.g(a);
        if ol == 0.0 {
            return (ok < 0.0).then(|| self.omega_m / -ok);
        }
        if ol > 0.0 {
            if ok >= 0.0 {
                return None;
            }
            let a_min = (-ok / (3.0 * ol)).sqrt();
            if a_min <= 1.0 || g(a_min) > 0.0 {
                return None;
            }
            return brent(g, 1.0, a_min, 0.0, 200).ok();
        }
        // Ω_Λ < 0: g is concave and eventually negative.
        let mut hi = 2.0;
        while g(hi) > 0.0 && hi < 1e100 {
            hi *= 2.0;
        }
        brent(g, 1.0, hi, 0.0, 200).ok()
    }

    /// H0·t(a) by quadrature (the general route, also for Einstein–de Sitter in tests).
    fn tau_numeric(&self, a: f64) -> f64 {
        if a.is_nan() || a < 0.0 {
            return f64::NAN;
        }
        if a == 0.0 {
            return 0.0;
        }
        if let Some(am) = self.max_scale_factor() {
            // Recollapsing: 1/(aE) has an inverse-square-root singularity at a_max, which the
            // substitution a = a_max sin²θ removes (the background is a shell with K = −Ω_k).
            if a > am {
                return f64::NAN;
            }
            let theta = (a / am).sqrt().min(1.0).asin();
            return self.shell_quadrature(-self.omega_k(), am, theta);
        }
        if a.is_infinite() {
            return f64::INFINITY;
        }
        let inner = |x: f64| 2.0 * x * x / self.g(x * x).sqrt();
        let x = a.sqrt();
        if x <= 1.0 {
            return quad(inner, 0.0, x);
        }
        // Past a = 1 the integrand is a power law in x: integrate in ln x.
        quad(inner, 0.0, 1.0) + quad(|s: f64| inner(s.exp()) * s.exp(), 0.0, x.ln())
    }

    /// H0·t(a), dimensionless.
    fn tau(&self, a: f64) -> f64 {
        if self.is_einstein_de_sitter() {
            if a.is_nan() || a < 0.0 {
                return f64::NAN;
            }
            return 2.0 / 3.0 * a.powf(1.5);
        }
        self.tau_numeric(a)
    }

    /// The scale factor at H0·t = τ by root finding on the quadrature.
    fn a_of_tau_numeric(&self, tau: f64) -> f64 {
        if tau.is_nan() || tau < 0.0 {
            return f64::NAN;
        }
        if tau == 0.0 {
            return 0.0;
        }
        let a_max = self.max_scale_factor();
        if let Some(am) = a_max {
            if tau > self.tau_numeric(am) {
                return f64::NAN;
            }
        } else if tau.is_infinite() {
            return f64::INFINITY;
        }
        let hi_max = a_max.unwrap_or(A_SEARCH_MAX);
        // Matter-dominated estimate as the starting point.
        let guess = (1.5 * tau * self.omega_m.sqrt())
            .powf(2.0 / 3.0)
            .clamp(1e-300, hi_max);
        match solve_in_log(|a| self.tau_numeric(a) - tau, guess, 1e-300, hi_max) {
            Some(a) => a,
            None if a_max.is_none() => f64::INFINITY,
            None => f64::NAN,
        }
    }

    fn a_of_tau(&self, tau: f64) -> f64 {
        if self.is_einstein_de_sitter() {
            if tau.is_nan() || tau < 0.0 {
                return f64::NAN;
            }
            return (1.5 * tau).powf(2.0 / 3.0);
        }
        self.a_of_tau_numeric(tau)
    }

    /// Cosmic time at scale factor a, in Gyr: t = ∫₀ᵃ da′/(a′H). NaN for a < 0 or past the
    /// maximum expansion of a recollapsing model.
    pub fn time_gyr(&self, a: f64) -> f64 {
        self.tau(a) * self.hubble_time_gyr()
    }

    /// Present age t0 in Gyr.
    pub fn t0_gyr(&self) -> f64 {
        self.time_gyr(1.0)
    }

    /// Cosmic time at a in units of t0.
    pub fn time_over_t0(&self, a: f64) -> f64 {
        self.tau(a) / self.tau(1.0)
    }

    /// Scale factor at cosmic time t (Gyr). Times past t0 are allowed. NaN for t < 0 or (in a
    /// recollapsing model) t past maximum expansion; +∞ if a exceeds 10¹⁵.
    pub fn scale_factor_at_gyr(&self, t_gyr: f64) -> f64 {
        self.a_of_tau(t_gyr / self.hubble_time_gyr())
    }

    /// Scale factor at cosmic time t/t0.
    pub fn scale_factor_at_t_over_t0(&self, t_over_t0: f64) -> f64 {
        self.a_of_tau(t_over_t0 * self.tau(1.0))
    }

    /// Heath's integral I(a) = ∫₀ᵃ da′/(a′E)³ = ∫₀^√a 2x⁴ dx / g(x²)^{3/2}.
    fn growth_integral(&self, a: f64) -> f64 {
        let inner = |x: f64| {
            let g = self.g(x * x);
            2.0 * x.powi(4) / (g * g.sqrt())
        };
        let x = a.sqrt();
        if x <= 1.0 {
            return quad(inner, 0.0, x);
        }
        quad(inner, 0.0, 1.0) + quad(|s: f64| inner(s.exp()) * s.exp(), 0.0, x.ln())
    }

    /// The growing mode normalised to D → a as a → 0: (5Ω_m/2) E(a) I(a) (numeric route).
    fn growth_early_normalised(&self, a: f64) -> f64 {
        if a.is_nan() || a < 0.0 {
            return f64::NAN;
        }
        if a == 0.0 {
            return 0.0;
        }
        if a > 1.0 {
            // At a_max, E = 0 times a divergent integral: the product is finite but this
            // form cannot deliver it, so maximum expansion itself is outside the domain.
            match self.max_scale_factor() {
                Some(am) if a >= am => return f64::NAN,
                _ => {}
            }
        }
        2.5 * self.omega_m * self.e_of_a(a) * self.growth_integral(a)
    }

    /// The linear growing mode normalised to D(a) → a as a → 0 (so D(1) < 1 when Λ or
    /// curvature suppress growth): the amplitude linear theory gives a perturbation that was
    /// δ = ε·a at early times is ε times this.
    pub fn growth_unnormalized(&self, a: f64) -> f64 {
        if self.is_einstein_de_sitter() {
            return if a >= 0.0 { a } else { f64::NAN };
        }
        self.growth_early_normalised(a)
    }

    /// Linear growing mode D(a), normalised to D(1) = 1 (Heath 1977). NaN for a < 0 or, in a
    /// recollapsing model, for a ≥ a_max (accuracy degrades within ~1e-6 of a_max).
    pub fn growth(&self, a: f64) -> f64 {
        if self.is_einstein_de_sitter() {
            return if a >= 0.0 { a } else { f64::NAN };
        }
        self.growth_early_normalised(a) / self.growth_early_normalised(1.0)
    }

    /// Logarithmic growth rate f = d ln D / d ln a. Differentiating Heath's integral,
    /// f = [5Ω_m a / D̃(a) − 3Ω_m − 2Ω_k a] / (2 g(a)), with D̃ the early-normalised growth
    /// ([`Cosmology::growth_unnormalized`]) and g = a³E²; f = 1 in Einstein–de Sitter.
    pub fn growth_rate(&self, a: f64) -> f64 {
        if a.is_nan() || a < 0.0 {
            return f64::NAN;
        }
        if self.is_einstein_de_sitter() || a == 0.0 {
            return 1.0;
        }
        let d = self.growth_early_normalised(a);
        (5.0 * self.omega_m * a / d - 3.0 * self.omega_m - 2.0 * self.omega_k() * a)
            / (2.0 * self.g(a))
    }

    /// Scale factor at which D(a) = d (inverse of [`Cosmology::growth`]); d may exceed 1.
    /// +∞ if D never reaches d while the model expands (Λ or curvature freeze growth at a
    /// finite D(∞)); NaN for d < 0 or when d is only reached after maximum expansion.
    pub fn scale_factor_at_growth(&self, d: f64) -> f64 {
        if d.is_nan() || d < 0.0 {
            return f64::NAN;
        }
        if d == 0.0 {
            return 0.0;
        }
        if self.is_einstein_de_sitter() {
            return d;
        }
        let a_max = self.max_scale_factor();
        let hi_max = a_max.unwrap_or(A_SEARCH_MAX);
        let d1 = self.growth_early_normalised(1.0);
        let guess = d.clamp(1e-300, hi_max);
        match solve_in_log(
            |a| self.growth_early_normalised(a) / d1 - d,
            guess,
            1e-300,
            hi_max,
        ) {
            Some(a) => a,
            None if a_max.is_none() => f64::INFINITY,
            None => f64::NAN,
        }
    }

    /// The tidal-torque growth factor a² dD/dt in km/s per Mpc/h (D dimensionless): linear
    /// angular momentum grows as this (∝ t in Einstein–de Sitter). Computed as a² f H D
    /// (Porciani, Dekel & Hoffman 2002, §2: L ∝ a²Ḋ).
    pub fn ttt_growth(&self, a: f64) -> f64 {
        if a.is_nan() || a < 0.0 {
            return f64::NAN;
        }
        if a == 0.0 {
            return 0.0;
        }
        if self.is_einstein_de_sitter() {
            return crate::units::H0_KMS_PER_MPC_H * a * a.sqrt();
        }
        a * a * self.growth_rate(a) * self.hubble(a) * self.growth(a)
    }

    // -----------------------------------------------------------------------------------------
    // Spherical collapse.
    //
    // A shell enclosing mass M, radius R = y·R₀ with (4π/3)ρ̄₀R₀³ = M, in time τ = H0 t obeys
    // y'' = −Ω_m/(2y²) + Ω_Λ y, with first integral y'² = Ω_m/y + Ω_Λ y² − K. The background
    // has K = −Ω_k. A shell whose early linear overdensity is ε·a has ΔK = K + Ω_k = (5/3)Ω_m ε
    // (the decaying mode carries no energy), so its linear overdensity at a is
    // δ_lin(a) = (3/5)(ΔK/Ω_m) D̃(a), D̃ → a early. It turns around at the smallest root y_ta
    // of P(y) = Ω_Λ y³ − K y + Ω_m and collapses at twice the turnaround time (the motion is
    // time-symmetric about turnaround).
    // -----------------------------------------------------------------------------------------

    /// The energy excess ΔK below which a shell never turns around: K must exceed
    /// min_y (Ω_m/y + Ω_Λ y²) = (3/2)Ω_m/y_m, y_m = (Ω_m/2Ω_Λ)^{1/3} for Ω_Λ > 0; 0 for Ω_Λ = 0.
    fn delta_k_threshold(&self) -> f64 {
        let ol = self.omega_lambda;
        let k_min = if ol > 0.0 {
            1.5 * self.omega_m / (self.omega_m / (2.0 * ol)).cbrt()
        } else if ol == 0.0 {
            0.0
        } else {
            f64::NEG_INFINITY
        };
        (k_min + self.omega_k()).max(0.0)
    }

    /// H0·t at turnaround for a shell of energy constant K, or `None` if it never turns
    /// around. With y = y_ta sin²θ the integral τ = ∫₀^{y_ta} √y dy/√P(y) becomes
    /// ∫₀^{π/2} 2 y_ta sin²θ / √Q dθ, Q(y) = P(y)/(y_ta − y) = K − Ω_Λ(y² + y y_ta + y_ta²),
    /// which is smooth.
    fn shell_turnaround_tau(&self, k: f64) -> Option<f64> {
        let (om, ol) = (self.omega_m, self.omega_lambda);
        if !k.is_finite() {
            return None;
        }
        let p = |y: f64| (ol * y * y - k) * y + om;
        let y_ta = if ol == 0.0 {
            if k <= 0.0 {
                return None;
            }
            om / k
        } else {
            let hi = if ol > 0.0 {
                let y_m = (om / (2.0 * ol)).cbrt();
                if p(y_m) >= 0.0 {
                    return None;
                }
                y_m
            } else if k > 0.0 {
                om / k
            } else {
                let mut hi = 1.0;
                while p(hi) >= 0.0 && hi < 1e100 {
                    hi *= 2.0;
                }
                hi
            };
            let mut y = brent(p, 0.0, hi, 0.0, 300).ok()?;
            // One Newton polish: Brent stops within a few ulps, this removes the last of it.
            let dp = 3.0 * ol * y * y - k;
            if dp != 0.0 {
                y -= p(y) / dp;
            }
            y
        };
        if k - 3.0 * ol * y_ta * y_ta <= 0.0 {
            return None;
        }
        let tau = self.shell_quadrature(k, y_ta, std::f64::consts::FRAC_PI_2);
        tau.is_finite().then_some(tau)
    }

    /// τ(y) = ∫₀^y √y′ dy′/√P(y′) for a shell of energy constant K whose turnaround radius
    /// (smallest root of P(y) = Ω_Λ y³ − K y + Ω_m) is y_ta, with y = y_ta sin²θ_max:
    /// ∫₀^θ_max 2 y_ta sin²θ / √Q(y_ta sin²θ) dθ, Q(y) = K − Ω_Λ(y² + y y_ta + y_ta²) > 0.
    fn shell_quadrature(&self, k: f64, y_ta: f64, theta_max: f64) -> f64 {
        let ol = self.omega_lambda;
        let q = |y: f64| k - ol * (y * y + y * y_ta + y_ta * y_ta);
        quad(
            |theta: f64| {
                let s2 = theta.sin().powi(2);
                2.0 * y_ta * s2 / q(y_ta * s2).sqrt()
            },
            0.0,
            theta_max,
        )
    }

    /// The linear overdensity, extrapolated to a, of a shell that turns around
    /// (`collapse = false`) or collapses (`true`) at a. Always the general route.
    fn spherical_threshold_numeric(&self, a: f64, collapse: bool) -> f64 {
        if a.is_nan() || a <= 0.0 {
            return f64::NAN;
        }
        let tau_a = self.tau_numeric(a);
        let d_a = self.growth_early_normalised(a);
        if !(tau_a.is_finite() && d_a.is_finite()) {
            return f64::NAN;
        }
        let target = if collapse { 0.5 * tau_a } else { tau_a };
        let thr = self.delta_k_threshold();
        let delta_eds = if collapse {
            DELTA_COLLAPSE_EDS
        } else {
            DELTA_TURNAROUND_EDS
        };
        // Solve in x = ΔK − threshold, which maps (0, ∞) onto turnaround times (∞, 0).
        let guess = (5.0 / 3.0 * self.omega_m * delta_eds / d_a).max(thr) - thr;
        let guess = guess.max(1e-6 * (thr + guess).max(1e-300));
        // A shell that never turns around has an infinite turnaround time; a huge finite
        // residual keeps the bracketing arithmetic finite.
        let resid = |x: f64| match self.shell_turnaround_tau(thr + x - self.omega_k()) {
            Some(t) => target - t,
            None => -1e300,
        };
        match solve_in_log(resid, guess, 1e-300, 1e300) {
            Some(x) => 0.6 * (thr + x) / self.omega_m * d_a,
            None => f64::NAN,
        }
    }

    /// Linear overdensity (extrapolated with D) at which a spherical top-hat turns around at
    /// scale factor a: 3/20 (6π)^(2/3) = 1.0624 in Einstein–de Sitter, dependent on a and the
    /// model otherwise: weakly in open models, strongly once Λ dominates (flat Ω_m = 0.3 gives
    /// 1.063 at a = 0.1 but 1.28 at a = 1, because Λ must also be overcome to turn around).
    ///
    /// For general models the shell equation R̈ = −GM/R² + (Λ/3)R is solved through its energy
    /// integral (turnaround time by one quadrature, the energy found by root finding), and
    /// the overdensity is extrapolated with the growing mode; see the module docs. NaN for
    /// a ≤ 0 or when no shell turns around at a.
    pub fn delta_turnaround(&self, a: f64) -> f64 {
        if self.is_einstein_de_sitter() {
            return if a > 0.0 {
                DELTA_TURNAROUND_EDS
            } else {
                f64::NAN
            };
        }
        self.spherical_threshold_numeric(a, false)
    }

    /// Linear overdensity at which a spherical top-hat collapses at a: 3/5 (3π/2)^(2/3) = 1.686
    /// in Einstein–de Sitter. Collapse is at twice the turnaround time, so this uses the same
    /// machinery as [`Cosmology::delta_turnaround`].
    pub fn delta_collapse(&self, a: f64) -> f64 {
        if self.is_einstein_de_sitter() {
            return if a > 0.0 {
                DELTA_COLLAPSE_EDS
            } else {
                f64::NAN
            };
        }
        self.spherical_threshold_numeric(a, true)
    }

    /// H0·t at turnaround (or collapse) for a perturbation with linear overdensity `delta0`
    /// extrapolated to a = 1; `None` if it never turns around.
    fn shell_event_tau(&self, delta0: f64, collapse: bool) -> Option<f64> {
        if !(delta0 > 0.0 && delta0.is_finite()) {
            return None;
        }
        let dk = 5.0 / 3.0 * self.omega_m * delta0 / self.growth_early_normalised(1.0);
        if dk.is_nan() || dk <= self.delta_k_threshold() {
            return None;
        }
        let t = self.shell_turnaround_tau(dk - self.omega_k())?;
        Some(if collapse { 2.0 * t } else { t })
    }

    fn shell_event_scale_factor(&self, delta0: f64, collapse: bool) -> Option<f64> {
        let a = self.a_of_tau_numeric(self.shell_event_tau(delta0, collapse)?);
        (a.is_finite() && a > 0.0).then_some(a)
    }

    /// Scale factor at which a spherical perturbation with linear overdensity `delta0`
    /// (extrapolated to a = 1) turns around; `None` if it never does (δ0 ≤ 0, or Λ prevents it).
    /// The result satisfies δ0·D(a) = δ_ta(a) ([`Cosmology::delta_turnaround`]); it may exceed 1.
    /// In Einstein–de Sitter a_ta = 1.0624/δ0, so t_ta/t0 = (1.0624/δ0)^{3/2}.
    pub fn turnaround_scale_factor(&self, delta0: f64) -> Option<f64> {
        if self.is_einstein_de_sitter() {
            return (delta0 > 0.0 && delta0.is_finite()).then(|| DELTA_TURNAROUND_EDS / delta0);
        }
        self.shell_event_scale_factor(delta0, false)
    }

    /// Scale factor at which a spherical perturbation with linear overdensity `delta0`
    /// (extrapolated to a = 1) collapses (at twice its turnaround time); `None` if it never
    /// turns around, or collapses only after the background's own maximum expansion.
    pub fn collapse_scale_factor(&self, delta0: f64) -> Option<f64> {
        if self.is_einstein_de_sitter() {
            return (delta0 > 0.0 && delta0.is_finite()).then(|| DELTA_COLLAPSE_EDS / delta0);
        }
        self.shell_event_scale_factor(delta0, true)
    }

    /// Cosmic time (Gyr) at which a perturbation with linear overdensity `delta0` (at a = 1)
    /// turns around; `None` if it never does. Unlike converting
    /// [`Cosmology::turnaround_scale_factor`], this is defined also when turnaround happens
    /// after a recollapsing background has passed maximum expansion.
    pub fn turnaround_time_gyr(&self, delta0: f64) -> Option<f64> {
        if self.is_einstein_de_sitter() {
            return self
                .turnaround_scale_factor(delta0)
                .map(|a| self.time_gyr(a));
        }
        Some(self.shell_event_tau(delta0, false)? * self.hubble_time_gyr())
    }
}

#[cfg(test)]
mod tests {
    //! Checks of the general (numeric) routes on Einstein–de Sitter, where the public methods
    //! take closed-form fast paths.
    use super::*;

    #[test]
    fn every_corner_of_the_ranges_is_handled() {
        // The models a job may state: expansion, growth and collapse stay finite where the
        // model expands from a = 0 (bouncing corners are refused by `new`).
        let ends = |r: &RangeInclusive<f64>| [*r.start(), *r.end()];
        let mut models = 0;
        for om in ends(&OMEGA_M_RANGE) {
            for ol in ends(&OMEGA_LAMBDA_RANGE).into_iter().chain([0.0, 0.7]) {
                for h in ends(&H_RANGE) {
                    assert_eq!(Cosmology::out_of_range(om, ol, h), None);
                    let Ok(c) = Cosmology::new(om, ol, h) else {
                        continue;
                    };
                    models += 1;
                    let values = [
                        c.t0_gyr(),
                        c.growth(0.02),
                        c.growth_rate(0.02),
                        c.ttt_growth(1.0),
                        c.delta_turnaround(1.0),
                        c.scale_factor_at_t_over_t0(0.5),
                        c.scale_factor_at_growth(0.5),
                        c.turnaround_scale_factor(3.0).unwrap_or(f64::NAN),
                    ];
                    assert!(values.iter().all(|v| v.is_finite()), "{c:?}: {values:?}");
                }
            }
        }
        assert_eq!(models, 14);
        let name = |om, ol, h| Cosmology::out_of_range(om, ol, h).map(|(name, _)| name);
        assert_eq!(name(0.3, 0.7, 1.7e16), Some("h"));
        assert_eq!(name(0.3, -1e16, 0.7), Some("omega_lambda"));
        assert_eq!(name(0.0, 0.7, 0.7), Some("omega_m"));
        assert_eq!(name(f64::NAN, 0.7, 0.7), Some("omega_m"));
    }

    #[test]
    fn numeric_routes_reproduce_einstein_de_sitter() {
        let c = Cosmology::einstein_de_sitter(0.7);
        for a in [1e-6, 0.01, 0.3, 1.0, 2.5, 40.0] {
            let tau = c.tau_numeric(a);
            assert!(
                (tau / (2.0 / 3.0 * a.powf(1.5)) - 1.0).abs() < 1e-13,
                "t({a})"
            );
            assert!(
                (c.a_of_tau_numeric(tau) / a - 1.0).abs() < 1e-13,
                "a(t({a}))"
            );
            let d = c.growth_early_normalised(a);
            assert!((d / a - 1.0).abs() < 1e-13, "D({a}) = {d}");
        }
        for a in [0.05, 1.0, 3.0] {
            let dta = c.spherical_threshold_numeric(a, false);
            let dc = c.spherical_threshold_numeric(a, true);
            assert!(
                (dta / DELTA_TURNAROUND_EDS - 1.0).abs() < 1e-10,
                "δ_ta({a}) = {dta}"
            );
            assert!(
                (dc / DELTA_COLLAPSE_EDS - 1.0).abs() < 1e-10,
                "δ_c({a}) = {dc}"
            );
        }
        let a_ta = c.shell_event_scale_factor(2.0, false).unwrap();
        assert!(
            (a_ta / (DELTA_TURNAROUND_EDS / 2.0) - 1.0).abs() < 1e-12,
            "{a_ta}"
        );
        let a_c = c.shell_event_scale_factor(0.5, true).unwrap();
        assert!(
            (a_c / (DELTA_COLLAPSE_EDS / 0.5) - 1.0).abs() < 1e-12,
            "{a_c}"
        );
    }

    #[test]
    fn eds_constants_match_closed_forms() {
        use std::f64::consts::PI;
        let ta = 3.0 / 20.0 * (6.0 * PI).powf(2.0 / 3.0);
        let c = 3.0 / 5.0 * (1.5 * PI).powf(2.0 / 3.0);
        assert!((DELTA_TURNAROUND_EDS - ta).abs() < 1e-15);
        assert!((DELTA_COLLAPSE_EDS - c).abs() < 1e-15);
    }
}
