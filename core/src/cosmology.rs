//! Friedmann–Robertson–Walker cosmology with matter, a cosmological constant and curvature:
//! expansion history, linear growth and spherical collapse.
//!
//! Time is measured in Gyr or in units of the present age t0; the Hubble rate in km/s per Mpc/h.

use thiserror::Error;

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

impl Cosmology {
    /// A validated model.
    ///
    /// # Errors
    /// When Ω_m ≤ 0, h ≤ 0, a parameter is not finite, or the model does not expand
    /// monotonically from a = 0 to a = 1 (it would recollapse or bounce).
    pub fn new(omega_m: f64, omega_lambda: f64, h: f64) -> Result<Self, CosmologyError> {
        let _ = (omega_m, omega_lambda, h);
        todo!()
    }

    /// Einstein–de Sitter: Ω_m = 1, Ω_Λ = 0.
    pub fn einstein_de_sitter(h: f64) -> Self {
        Self { omega_m: 1.0, omega_lambda: 0.0, h }
    }

    /// Curvature density parameter Ω_k = 1 − Ω_m − Ω_Λ.
    pub fn omega_k(&self) -> f64 {
        1.0 - self.omega_m - self.omega_lambda
    }

    /// E(a) = H(a)/H0.
    pub fn e_of_a(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// H(a) in km/s per Mpc/h (so H0 = 100 km/s per Mpc/h for every h).
    pub fn hubble(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Cosmic time at scale factor a, in Gyr.
    pub fn time_gyr(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Present age t0 in Gyr.
    pub fn t0_gyr(&self) -> f64 {
        todo!()
    }

    /// Cosmic time at a in units of t0.
    pub fn time_over_t0(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Scale factor at cosmic time t (Gyr). Times past t0 are allowed.
    pub fn scale_factor_at_gyr(&self, t_gyr: f64) -> f64 {
        let _ = t_gyr;
        todo!()
    }

    /// Scale factor at cosmic time t/t0.
    pub fn scale_factor_at_t_over_t0(&self, t_over_t0: f64) -> f64 {
        let _ = t_over_t0;
        todo!()
    }

    /// Linear growing mode D(a), normalised to D(1) = 1.
    pub fn growth(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Logarithmic growth rate f = d ln D / d ln a.
    pub fn growth_rate(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Scale factor at which D(a) = d (inverse of [`Cosmology::growth`]); d may exceed 1.
    pub fn scale_factor_at_growth(&self, d: f64) -> f64 {
        let _ = d;
        todo!()
    }

    /// The tidal-torque growth factor a² dD/dt in km/s per Mpc/h (D dimensionless): linear
    /// angular momentum grows as this (∝ t in Einstein–de Sitter).
    pub fn ttt_growth(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Linear overdensity (extrapolated with D) at which a spherical top-hat turns around at
    /// scale factor a: 3/20 (6π)^(2/3) = 1.0624 in Einstein–de Sitter, weakly dependent on a
    /// and the model otherwise.
    pub fn delta_turnaround(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Linear overdensity at which a spherical top-hat collapses at a: 3/5 (3π/2)^(2/3) = 1.686
    /// in Einstein–de Sitter.
    pub fn delta_collapse(&self, a: f64) -> f64 {
        let _ = a;
        todo!()
    }

    /// Scale factor at which a spherical perturbation with linear overdensity `delta0`
    /// (extrapolated to a = 1) turns around; `None` if it never does (δ0 ≤ 0, or Λ prevents it).
    pub fn turnaround_scale_factor(&self, delta0: f64) -> Option<f64> {
        let _ = delta0;
        todo!()
    }
}
