//! The analytic models of spin alignment in §8 of the paper: the Lee & Pen (2000) ansatz
//! (eq. 15), the η₂(r) it predicts (eqs. 18 and 19), the amplitude a fitted to a measured
//! η₂, and a estimated directly from the alignment of spins with the shear.
//!
//! Conventions: T is the tidal (shear) tensor, T′ = T − (tr T/3) I its traceless part and
//! T̂ = T′/√(T′:T′) the unit traceless shear (T′:T′ = T′_ij T′_ij); L̂ is the unit spin. ξ_M,
//! σ_M² = ξ_M(0) and J_n(r) = n r⁻ⁿ ∫₀ʳ qⁿ⁻¹ ξ_M(q) dq are those of the linear density
//! smoothed with a top-hat of radius R, at the normalisation of their source (z = 0 for a
//! [`PowerSpectrum`]); lengths are comoving Mpc/h.
//!
//! # The direct estimate of a
//! Eq. 15 is ⟨L̂_i L̂_j | T̂⟩ = (1 + a)/3 δ_ij − a (T̂²)_ij. Contracting it with (T̂²)_ij gives
//! ⟨L̂ᵀT̂²L̂⟩ = (1 + a)/3 tr T̂² − a tr T̂⁴. For a traceless symmetric 3×3 matrix Cayley–Hamilton
//! reads T̂³ = ½(tr T̂²) T̂ + (det T̂) I, so tr T̂⁴ = ½(tr T̂²)² + (det T̂) tr T̂ = ½(tr T̂²)², and
//! with tr T̂² = 1
//!
//! ⟨L̂ᵀT̂²L̂⟩ = (1 + a)/3 − a/2 = 1/3 − a/6,  i.e.  a = 2 − 6⟨L̂ᵀT̂²L̂⟩.
//!
//! Per halo L̂ᵀT̂²L̂ = |T̂L̂|² lies in [0, 2/3]; [`direct_amplitude`] averages it. Only T̂² enters,
//! so neither the sign convention of T nor its trace matters.
//!
//! # η₂ under the ansatz
//! If the inertia tensors at different places are independent, the average over them can be
//! taken first: ⟨(L̂·L̂′)²⟩ = ⟨M:M′⟩ with M = (1 + a)/3 I − a T̂². Since tr T̂² = 1,
//! M:M′ = (1 + a)²/3 − 2a(1 + a)/3 + a² tr(T̂²T̂′²) = (1 − a²)/3 + a² tr(T̂²T̂′²), so
//!
//! η₂(r) = a² (⟨tr(T̂²(x) T̂²(x′))⟩ − 1/3).
//!
//! At r = 0 this is exactly a²/6 (tr T̂⁴ = ½), which eq. 18, [`lee_pen`], reproduces.
//!
//! Eq. (tthat) of the paper replaces ⟨tr(T̂²T̂′²)⟩ by ⟨tr(T²T′²)⟩/⟨T:T⟩² for the Gaussian
//! traceless tidal tensor T_ab = ∂_a∂_bΦ − δ_ab δ_M/3 (∇²Φ = δ_M). Its cross-correlation is
//! C_abcd(r) = ⟨T_ab(x) T_cd(x + r)⟩ = ∫d³k/(2π)³ P W²(kR) (k̂_ak̂_b − δ_ab/3)(k̂_ck̂_d − δ_cd/3)
//! e^{ik·r}; at r = 0, C = (2σ²/15)[(δ_acδ_bd + δ_adδ_bc)/2 − δ_abδ_cd/3], so ⟨T:T⟩ = 2σ²/3.
//! Wick's theorem splits ⟨T_ikT_kjT′_ilT′_lj⟩ into ⟨T:T⟩²/3, which cancels the −1/3, and two
//! connected terms:
//!
//! η₂/a² = [C_ikil C_kjlj + C_iklj C_kjil] / ⟨T:T⟩².
//!
//! Expanding e^{ik·r} in Legendre polynomials makes C a combination of ∫P W² j_l(kr) for
//! l = 0, 2, 4, which are ξ, J3 − ξ and ξ + (5/2) J3 − (7/2) J5 (j₂ = K₃ − j₀ and
//! j₄ = j₀ + (5/2) K₃ − (7/2) K₅ for the kernels K_n of [`crate::spectrum::j_n_kernel`]).
//! Doing the contractions,
//!
//! η₂/a² = (9/4σ⁴) [4/9 ξ² + 28/27 J3 ξ − 8/5 J5 ξ + 40/27 J3² − 4 J3 J5 + 14/5 J5²]
//!       = [ξ² + 7/3 J3 ξ − 18/5 J5 ξ + 10/3 J3² − 9 J3 J5 + 63/10 J5²] / σ⁴.
//!
//! **This is not eq. 19 as printed.** The paper (quoting Catelan & Porciani 2001, eq. 20)
//! prints 8/9 for the J3 ξ coefficient and 14/9 for J3², instead of 28/27 and 40/27; the other
//! four agree. The printed form fails the r → 0 limit: with ξ = J3 = J5 = σ² it gives 1/5,
//! while the Wick expression must give ⟨tr T⁴⟩/⟨tr T²⟩² − 1/3 = 7/10 − 1/3 = 11/30 (tr T² is
//! 2σ²/15 times a χ² with five degrees of freedom, and tr T⁴ = ½(tr T²)²). The form above
//! also matches a direct quadrature of C_abcd for τCDM to 4e-9 at 0.5–15 Mpc/h
//! (`core/tests/science/alignment.rs`), where the printed form is off by −45 % at 0.5 Mpc/h, −29 % at
//! 3 and +11 % at 15 (R = 0.95 Mpc/h). [`catelan_porciani`] is the verified form;
//! [`catelan_porciani_as_printed`] keeps the printed one for comparison with the paper's
//! figures.
//!
//! For a power law ξ ∝ r^−γ, J_n = nξ/(n − γ) and η₂/a² = c(γ) ξ²/σ⁴ with
//! c(γ) = (2γ⁴ − 10γ³ + 79γ² − 176γ + 165) / (2(3 − γ)²(5 − γ)²): 11/30 at γ = 0, 0.469 at
//! γ = 1, 2.27 at γ = 1.8 (the printed form gives (γ⁴ − 4γ³ + 28γ² − 48γ + 45)/((3 − γ)²(5 − γ)²)).
//! Eq. 18 has c = 1/6 at every γ. Note that the approximation (tthat) itself overshoots at
//! r = 0 (11/30 against the exact 1/6).
//!
//! # The measured spectrum
//! [`MeasuredSpectrum`] takes the density δ = −∇·S of a Zel'dovich displacement field on its
//! own grid, δ_k = −i k·S_k with k = (2π/L)·(integer frequency) (Nyquist index as −N/2, the
//! convention of the top-hat sums in [`crate::torque::tophat`]), and the power of each mode,
//! P = V |δ_k|²/N⁶ (the convention of [`crate::synth::ic`], ⟨|δ_k|²⟩ = N⁶P/V), so that
//! (1/V) Σ_k P is the grid mean of δ². Its ξ_M(r) = (1/V) Σ_{k≠0} P W²(kR) sinc(kr) is the
//! grid's correlation function averaged over the directions of r. W, sinc and K_n depend on
//! |k| only, so compressing the modes to one entry per distinct integer |n|² loses nothing.

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use crate::field::frequency;
use crate::spectrum::{PowerSpectrum, j_n_kernel, sinc, tophat_window};
use crate::torque::tophat::DisplacementField;

/// Linear statistics of a top-hat smoothed density field: both sources, the analytic
/// [`PowerSpectrum`] and a [`MeasuredSpectrum`], implement it. Lengths in Mpc/h.
pub trait LinearStatistics: Sync {
    /// σ_M² = ξ_M(0), the variance of the density smoothed with a top-hat of radius
    /// `smoothing_r`.
    fn sigma_sq(&self, smoothing_r: f64) -> f64;
    /// ξ_M(r), the correlation function of the smoothed density at separation `r`.
    fn xi(&self, r: f64, smoothing_r: f64) -> f64;
    /// J_n(r) = n r⁻ⁿ ∫₀ʳ qⁿ⁻¹ ξ_M(q) dq (at least n = 3 and 5 are supported); J_n(0) = σ_M².
    fn j_n(&self, n: u32, r: f64, smoothing_r: f64) -> f64;
}

impl LinearStatistics for PowerSpectrum {
    fn sigma_sq(&self, smoothing_r: f64) -> f64 {
        self.sigma_sq_tophat(smoothing_r)
    }

    fn xi(&self, r: f64, smoothing_r: f64) -> f64 {
        self.xi_smoothed(r, smoothing_r)
    }

    fn j_n(&self, n: u32, r: f64, smoothing_r: f64) -> f64 {
        PowerSpectrum::j_n(self, n, r, smoothing_r)
    }
}

/// All modes of one |k| on the grid.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Shell {
    /// |k|, h/Mpc.
    pub k: f64,
    /// Mean power of the modes, (Mpc/h)³.
    pub power: f64,
    /// Number of modes, counting k and −k separately.
    pub modes: usize,
}

/// The density power spectrum measured from a displacement field, compressed to one [`Shell`]
/// per distinct integer |n|² of the grid's wave vectors (k = 2πn/L), in increasing k. Every
/// mode but k = 0 is kept, so ξ_M(r) = (1/V) Σ_k P(k) W²(kR) sinc(kr) over the grid exactly
/// (module documentation), at the same normalisation as [`PowerSpectrum`]
/// (σ² = (1/2π²)∫k²P W² dk ↔ (1/V) Σ_k P W²). Its statistics accept R = 0 (the unsmoothed
/// grid field); a negative or non-finite R gives NaN.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MeasuredSpectrum {
    box_size: f64,
    shells: Vec<Shell>,
}

/// Planes of the grid per partial histogram: fixed by N alone, so the order of the additions,
/// and the bits of the result, do not depend on the thread count.
fn planes_per_block(n: usize) -> usize {
    n.div_ceil(16)
}

/// The power of δ per |m|² (m the integer frequencies) and the number of modes, from
/// k·S(k)/kf = Σ_a m_a S_a(k) on the whole grid (index (i·N + j)·N + k): the shells of
/// [`MeasuredSpectrum::from_displacement`].
pub(crate) fn delta_power(m_dot_s: &[Complex64], n: usize, box_size: f64) -> Vec<(f64, usize)> {
    let kf = 2.0 * std::f64::consts::PI / box_size;
    let half = (n / 2) as i64;
    let max_m2 = (3 * half * half) as usize;
    let cells = (n * n * n) as f64;
    let norm = box_size.powi(3) / (cells * cells);
    let block = planes_per_block(n);
    // One histogram (power sum, mode count) per block of planes, summed in plane order.
    let partial: Vec<Vec<(f64, usize)>> = (0..n.div_ceil(block))
        .into_par_iter()
        .map(|b| {
            let mut hist = vec![(0.0, 0usize); max_m2 + 1];
            for i in b * block..((b + 1) * block).min(n) {
                let fi = frequency(i, n);
                for j in 0..n {
                    let fj = frequency(j, n);
                    for k in 0..n {
                        let fk = frequency(k, n);
                        let m2 = (fi * fi + fj * fj + fk * fk) as usize;
                        if m2 == 0 {
                            continue;
                        }
                        // |k·S_k|² = |δ_k|².
                        let d = m_dot_s[(i * n + j) * n + k];
                        let e = &mut hist[m2];
                        e.0 += d.norm_sqr() * kf * kf * norm;
                        e.1 += 1;
                    }
                }
            }
            hist
        })
        .collect();
    let mut total = vec![(0.0, 0usize); max_m2 + 1];
    for hist in &partial {
        for (t, h) in total.iter_mut().zip(hist) {
            t.0 += h.0;
            t.1 += h.1;
        }
    }
    total
}

impl MeasuredSpectrum {
    /// The spectrum of δ = −∇·S for the displacement `field`, at the field's own epoch.
    pub fn from_displacement(field: &DisplacementField) -> Self {
        let box_size = field.box_size();
        let kf = 2.0 * std::f64::consts::PI / box_size;
        let total = field.delta_power();
        let shells = total
            .iter()
            .enumerate()
            .filter(|(_, t)| t.1 > 0)
            .map(|(m2, &(p, modes))| Shell {
                k: kf * (m2 as f64).sqrt(),
                power: p / modes as f64,
                modes,
            })
            .collect();
        Self { box_size, shells }
    }

    /// The same spectrum with every power multiplied by `factor` (e.g. (D(1)/D(a))² to take a
    /// field measured at scale factor a to z = 0).
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            box_size: self.box_size,
            shells: self
                .shells
                .iter()
                .map(|s| Shell {
                    power: s.power * factor,
                    ..*s
                })
                .collect(),
        }
    }

    /// The shells, in increasing k.
    pub fn shells(&self) -> &[Shell] {
        &self.shells
    }

    /// The box side, Mpc/h.
    pub fn box_size(&self) -> f64 {
        self.box_size
    }

    /// (1/V) Σ_k P W²(kR) K(k) over the shells, in shell order; NaN unless R is finite and
    /// ≥ 0 (R = 0 is the unsmoothed grid field, finite on a grid).
    fn smoothed_sum(&self, smoothing_r: f64, kernel: impl Fn(f64) -> f64) -> f64 {
        if !(smoothing_r.is_finite() && smoothing_r >= 0.0) {
            return f64::NAN;
        }
        let sum: f64 = self
            .shells
            .iter()
            .map(|s| {
                let w = tophat_window(s.k * smoothing_r);
                s.modes as f64 * s.power * w * w * kernel(s.k)
            })
            .sum();
        sum / self.box_size.powi(3)
    }
}

impl LinearStatistics for MeasuredSpectrum {
    fn sigma_sq(&self, smoothing_r: f64) -> f64 {
        self.smoothed_sum(smoothing_r, |_| 1.0)
    }

    fn xi(&self, r: f64, smoothing_r: f64) -> f64 {
        let r = r.abs();
        self.smoothed_sum(smoothing_r, |k| sinc(k * r))
    }

    /// Exact on the grid, with the kernels of [`crate::spectrum::j_n_kernel`]; NaN for n = 0
    /// or r < 0. n = 1 integrates its kernel numerically per shell (slow).
    fn j_n(&self, n: u32, r: f64, smoothing_r: f64) -> f64 {
        if n == 0 || r.is_nan() || r < 0.0 {
            return f64::NAN;
        }
        self.smoothed_sum(smoothing_r, |k| j_n_kernel(n, k * r))
    }
}

/// η₂(r)/a² of Catelan & Porciani (2001) under the Lee–Pen ansatz, the paper's eq. 19 **with
/// the coefficients derived in the module documentation** (28/27 for J3 ξ and 40/27 for J3²,
/// where the paper prints 8/9 and 14/9):
/// [ξ² + 7/3 J3 ξ − 18/5 J5 ξ + 10/3 J3² − 9 J3 J5 + 63/10 J5²]/σ⁴, for the smoothed ξ_M(r),
/// J_3(r), J_5(r) and σ_M² (σ² > 0). 11/30 at r = 0.
pub fn catelan_porciani(xi: f64, j3: f64, j5: f64, sigma_sq: f64) -> f64 {
    (xi * xi + 7.0 / 3.0 * j3 * xi - 18.0 / 5.0 * j5 * xi + 10.0 / 3.0 * j3 * j3 - 9.0 * j3 * j5
        + 63.0 / 10.0 * j5 * j5)
        / (sigma_sq * sigma_sq)
}

/// η₂(r)/a² of eq. 19 exactly as printed in the paper,
/// (9/4σ⁴)(4/9 ξ² + 8/9 J3 ξ − 8/5 J5 ξ + 14/9 J3² − 4 J3 J5 + 14/5 J5²). It is not the Wick
/// result it claims to be (1/5 instead of 11/30 at r = 0; module documentation); kept to
/// compare with the paper's figures and fitted amplitudes.
pub fn catelan_porciani_as_printed(xi: f64, j3: f64, j5: f64, sigma_sq: f64) -> f64 {
    9.0 / (4.0 * sigma_sq * sigma_sq)
        * (4.0 / 9.0 * xi * xi + 8.0 / 9.0 * j3 * xi - 8.0 / 5.0 * j5 * xi + 14.0 / 9.0 * j3 * j3
            - 4.0 * j3 * j5
            + 14.0 / 5.0 * j5 * j5)
}

/// η₂(r)/a² of Lee & Pen (2000), the paper's eq. 18: (ξ_M/σ_M²)²/6 (σ² > 0).
pub fn lee_pen(xi: f64, sigma_sq: f64) -> f64 {
    let x = xi / sigma_sq;
    x * x / 6.0
}

/// One model evaluation at separation r.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelPoint {
    /// Separation, Mpc/h.
    pub r: f64,
    /// ξ_M(r).
    pub xi: f64,
    /// J_3(r).
    pub j3: f64,
    /// J_5(r).
    pub j5: f64,
    /// η₂/a² of [`catelan_porciani`] (eq. 19, verified coefficients).
    pub catelan_porciani: f64,
    /// η₂/a² of eq. 19 as printed ([`catelan_porciani_as_printed`]).
    pub catelan_porciani_printed: f64,
    /// η₂/a² of [`lee_pen`] (eq. 18).
    pub lee_pen: f64,
}

/// The models at each of `radii` (Mpc/h) for top-hat smoothing radius `smoothing_r`, in input
/// order (each point independently, so the result does not depend on the thread count).
pub fn model_points(
    stats: &dyn LinearStatistics,
    radii: &[f64],
    smoothing_r: f64,
) -> Vec<ModelPoint> {
    let sigma_sq = stats.sigma_sq(smoothing_r);
    radii
        .par_iter()
        .map(|&r| {
            let xi = stats.xi(r, smoothing_r);
            let j3 = stats.j_n(3, r, smoothing_r);
            let j5 = stats.j_n(5, r, smoothing_r);
            ModelPoint {
                r,
                xi,
                j3,
                j5,
                catelan_porciani: catelan_porciani(xi, j3, j5, sigma_sq),
                catelan_porciani_printed: catelan_porciani_as_printed(xi, j3, j5, sigma_sq),
                lee_pen: lee_pen(xi, sigma_sq),
            }
        })
        .collect()
}

/// The amplitude a of eq. 15 fitted so that a² × shape = η₂ in one bin, with its one-sigma
/// range. Only a² is constrained, so a ≥ 0 here.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FittedAmplitude {
    /// √(η₂/shape); `None` when η₂ ≤ 0 (or an input is invalid).
    pub a: Option<f64>,
    /// √((η₂ − error)/shape), or 0 when η₂ − error ≤ 0 < η₂; `None` with `a`.
    pub a_low: Option<f64>,
    /// √((η₂ + error)/shape), the upper bound, also when η₂ ≤ 0 < η₂ + error.
    pub a_high: Option<f64>,
}

/// Fits a in a² · `shape` = `eta2` (shape = η₂/a² of a model in the bin, e.g.
/// [`catelan_porciani`]), the range from `eta2` ∓ `eta2_error`, asymmetric like the paper's
/// a = 0.56 (+0.03 −0.04).
///
/// Everything is `None` unless `shape` is finite and positive and `eta2` finite; the bounds are
/// `None` unless `eta2_error` is finite and ≥ 0. Never panics.
pub fn fit_amplitude(eta2: f64, eta2_error: f64, shape: f64) -> FittedAmplitude {
    let none = FittedAmplitude {
        a: None,
        a_low: None,
        a_high: None,
    };
    if !(shape.is_finite() && shape > 0.0 && eta2.is_finite()) {
        return none;
    }
    let a = (eta2 > 0.0).then(|| (eta2 / shape).sqrt());
    if !(eta2_error.is_finite() && eta2_error >= 0.0) {
        return FittedAmplitude { a, ..none };
    }
    let high = eta2 + eta2_error;
    FittedAmplitude {
        a,
        a_low: a.map(|_| ((eta2 - eta2_error).max(0.0) / shape).sqrt()),
        a_high: (high > 0.0).then(|| (high / shape).sqrt()),
    }
}

/// a estimated from the spin–shear alignment of individual haloes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DirectAmplitude {
    /// a = 2 − 6⟨L̂ᵀT̂²L̂⟩.
    pub a: f64,
    /// Its standard error, 6·std/√N (sample standard deviation, N − 1).
    pub error: f64,
    /// Haloes used, N.
    pub haloes: usize,
}

/// a = 2 − 6⟨L̂ᵀT̂²L̂⟩ (module documentation) over haloes with spins `spins` (any length) and
/// shear tensors `shears` (any normalisation, sign or trace; the symmetric part is used), in
/// order, sequentially.
///
/// Haloes with a zero or non-finite spin, or an isotropic (T′ = 0) or non-finite shear, are
/// skipped; `None` when fewer than two remain (no error can be estimated).
///
/// # Panics
/// If the slices differ in length.
pub fn direct_amplitude(spins: &[[f64; 3]], shears: &[[[f64; 3]; 3]]) -> Option<DirectAmplitude> {
    assert_eq!(spins.len(), shears.len(), "one shear per spin");
    let values: Vec<f64> = spins
        .iter()
        .zip(shears)
        .filter_map(|(l, t)| spin_shear_alignment(l, t))
        .collect();
    let n = values.len();
    if n < 2 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    Some(DirectAmplitude {
        a: 2.0 - 6.0 * mean,
        error: 6.0 * (var / n as f64).sqrt(),
        haloes: n,
    })
}

/// L̂ᵀT̂²L̂ = |T̂L̂|² for one halo, `None` for a zero spin, an isotropic shear or non-finite input.
fn spin_shear_alignment(l: &[f64; 3], t: &[[f64; 3]; 3]) -> Option<f64> {
    let l2 = l.iter().map(|c| c * c).sum::<f64>();
    let trace = (t[0][0] + t[1][1] + t[2][2]) / 3.0;
    let tp: [[f64; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| 0.5 * (t[i][j] + t[j][i]) - if i == j { trace } else { 0.0 })
    });
    let tt = tp.iter().flatten().map(|c| c * c).sum::<f64>();
    if !(l2.is_finite() && l2 > 0.0 && tt.is_finite() && tt > 0.0) {
        return None;
    }
    let tl: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| tp[i][j] * l[j]).sum());
    Some(tl.iter().map(|c| c * c).sum::<f64>() / (tt * l2))
}
