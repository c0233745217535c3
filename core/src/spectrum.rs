//! Linear CDM power spectra and the statistics derived from them.
//!
//! Conventions: k in h/Mpc, P(k) in (Mpc/h)³ at z = 0 (linear), with
//! σ²(R) = (1/2π²) ∫ k² P(k) W²(kR) dk for the top-hat window W(x) = 3 (sin x − x cos x)/x³.

use thiserror::Error;

/// Impossible spectrum parameters.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SpectrumError {
    /// A parameter is out of its range.
    #[error("invalid power spectrum: {0}")]
    Invalid(String),
}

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

/// The top-hat window in Fourier space, W(x) = 3 (sin x − x cos x)/x³, accurate at small x.
pub fn tophat_window(x: f64) -> f64 {
    let _ = x;
    todo!()
}

impl PowerSpectrum {
    /// A spectrum normalised to σ(8 Mpc/h) = `sigma8`.
    ///
    /// # Errors
    /// When Γ ≤ 0, σ8 ≤ 0 or a parameter is not finite.
    pub fn normalized(transfer: Transfer, gamma: f64, n: f64, sigma8: f64) -> Result<Self, SpectrumError> {
        let _ = (transfer, gamma, n, sigma8);
        todo!()
    }

    /// The paper's τCDM spectrum: EBW, Γ = 0.21, n = 1, σ8 = 0.51.
    pub fn tau_cdm() -> Self {
        Self::normalized(Transfer::Ebw, 0.21, 1.0, 0.51).expect("valid parameters")
    }

    /// The transfer function T(k).
    pub fn transfer_fn(&self, k: f64) -> f64 {
        let _ = k;
        todo!()
    }

    /// P(k) in (Mpc/h)³ at z = 0; zero for k ≤ 0.
    pub fn power(&self, k: f64) -> f64 {
        let _ = k;
        todo!()
    }

    /// σ(R): rms linear overdensity at z = 0 in top-hat spheres of radius R (Mpc/h).
    pub fn sigma_tophat(&self, r: f64) -> f64 {
        let _ = r;
        todo!()
    }

    /// ξ_M(r): the correlation function at separation r of the linear field smoothed with a
    /// top-hat of radius `smoothing_r` (both Mpc/h), (1/2π²) ∫ k² P W²(kR) sin(kr)/(kr) dk.
    /// ξ_M(0) = σ²(R).
    pub fn xi_smoothed(&self, r: f64, smoothing_r: f64) -> f64 {
        let _ = (r, smoothing_r);
        todo!()
    }

    /// J_n(r) = n r⁻ⁿ ∫₀ʳ qⁿ⁻¹ ξ_M(q) dq for the top-hat smoothed field (n = 3, 5 in the
    /// Catelan–Porciani model).
    pub fn j_n(&self, n: u32, r: f64, smoothing_r: f64) -> f64 {
        let _ = (n, r, smoothing_r);
        todo!()
    }
}
