//! Method 1 of the paper (standard TTT): the deformation tensor of the linear displacement
//! field at the proto-halo's centre, top-hat smoothed at the halo's own radius.
//!
//! The displacement S(q) = x_IC − q of every lattice particle is transformed once; the
//! smoothed derivatives at any point q̄ are then exact Fourier sums,
//! ∂_j S_i(q̄) = N⁻³ Re Σ_k W(kR) (i k_j) S_i(k) e^{ik·q̄}, and likewise the second derivatives.
//! Every mode but k = 0 is summed, Nyquist ones included (at frequency −N/2), and the real part
//! taken. The gradient is symmetrised (the deformation tensor of a potential flow is symmetric)
//! and the second derivatives symmetrised over all three indices (those of a potential's third
//! derivatives).
//!
//! [`DisplacementField::smoothed_at`] evaluates that sum term by term: the reference.
//! [`DisplacementField::smoothed_many`] serves a whole halo catalogue at once, in one of two
//! ways:
//! - **exact** ([`exact`]): the same sum over half the spectrum, row by row, O(N³) per halo
//!   (about 100 ms a halo on one core at 256³); equal to the reference to rounding.
//! - **grid** ([`grid`]): the window separated from the mode by Chebyshev interpolation in R
//!   over the haloes' band of radii, and each of its terms evaluated at every halo by a
//!   non-uniform FFT, oversampled in x and y and exact in z. Its cost is set by the number of
//!   terms, which grows with k_max (R_hi − R_lo), so [`DisplacementField::plan`] puts the
//!   smallest haloes, the many, on the grid and sums the few large ones exactly, choosing the
//!   split by a cost model. Measured against the reference (the `grid_error_table` test): see
//!   [`grid`].
//!
//! The plan is made once for all haloes; a subset of them, a range of haloes, then evaluates to
//! the same bits as within the whole.

// Explicit indices mirror the tensor formulas.
#![allow(clippy::needless_range_loop)]

use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use crate::field::{Fft3, frequency};
use crate::progress::{Cancelled, Progress};
use crate::spectrum::tophat_window;

use super::tensors::{Mat3, Tensor3};

pub mod exact;
pub mod grid;

/// The smoothing window W(kR) of the derivatives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Window {
    /// The sharp sphere of radius R, W = 3(sin x − x cos x)/x³: the paper's window.
    #[default]
    TopHat,
    /// The Gaussian e^(−x²/2) of dispersion R.
    Gaussian,
}

impl Window {
    /// W at x = kR.
    pub fn at(self, x: f64) -> f64 {
        match self {
            Self::TopHat => tophat_window(x),
            Self::Gaussian => (-0.5 * x * x).exp(),
        }
    }

    /// The radius of this window that holds the mass of a top-hat of radius `tophat_radius`:
    /// (2π)^{3/2} R³ = (4π/3) R_th³ for the Gaussian, about 0.643 R_th.
    pub fn radius_of_equal_mass(self, tophat_radius: f64) -> f64 {
        match self {
            Self::TopHat => tophat_radius,
            Self::Gaussian => {
                let pi = std::f64::consts::PI;
                tophat_radius * (4.0 * pi / 3.0).cbrt() / (2.0 * pi).sqrt()
            }
        }
    }
}

/// The Fourier transform of a displacement field on an N³ Lagrangian lattice.
#[derive(Debug, Clone)]
pub struct DisplacementField {
    n: usize,
    box_size: f64,
    /// The modes of the half spectrum kz ∈ [0, N/2]; those of kz > N/2 are their mirrors'
    /// conjugates (the displacement is real).
    half: exact::HalfModes,
    /// The power of δ = −∇·S per |m|² (m the integer frequencies), with its mode count: see
    /// [`crate::alignment::MeasuredSpectrum::from_displacement`].
    delta_power: Vec<(f64, usize)>,
}

/// Smoothed derivatives of the displacement at one point (dimensionless and per Mpc/h).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothedDerivatives {
    /// ∂S_i/∂q_j, symmetrised.
    pub gradient: Mat3,
    /// ∂²S_i/∂q_j∂q_k, symmetrised over all three indices.
    pub hessian: Tensor3,
}

impl DisplacementField {
    /// Transforms the displacement `s` given per lattice site (index (i·N + j)·N + k, i slowest),
    /// in Mpc/h, for a box of side `box_size`.
    ///
    /// # Panics
    /// If `s.len() != n³`.
    pub fn new(s: &[[f64; 3]], n: usize, box_size: f64) -> Self {
        assert_eq!(s.len(), n * n * n, "one displacement per lattice site");
        let fft = Fft3::new(n);
        let nz = n / 2 + 1;
        let mut half = exact::HalfModes {
            nz,
            re: [Vec::new(), Vec::new(), Vec::new()],
            im: [Vec::new(), Vec::new(), Vec::new()],
        };
        // One component's whole spectrum at a time: its half is kept, and its part of
        // k·S(k) = Σ_a k_a S_a(k) (for the spectrum of δ) added in the order a = x, y, z.
        let mut k_dot_s: Vec<Complex64> = Vec::new();
        let mut buffer = Vec::new();
        for a in 0..3 {
            let mut c: Vec<Complex64> = s.iter().map(|v| Complex64::new(v[a], 0.0)).collect();
            fft.forward_with_buffer(&mut c, &mut buffer);
            let split = |part: fn(&Complex64) -> f64| -> Vec<f64> {
                let mut out = vec![0.0; n * n * nz];
                out.par_chunks_mut(nz).enumerate().for_each(|(row, line)| {
                    for (kz, v) in line.iter_mut().enumerate() {
                        *v = part(&c[row * n + kz]);
                    }
                });
                out
            };
            half.re[a] = split(|c| c.re);
            half.im[a] = split(|c| c.im);
            let f_a = |idx: usize| frequency([idx / (n * n), (idx / n) % n, idx % n][a], n) as f64;
            if a == 0 {
                c.par_iter_mut()
                    .enumerate()
                    .for_each(|(idx, v)| *v *= f_a(idx));
                k_dot_s = c;
            } else {
                k_dot_s
                    .par_iter_mut()
                    .zip(&c)
                    .enumerate()
                    .for_each(|(idx, (d, v))| *d += *v * f_a(idx));
            }
        }
        drop(buffer);
        let delta_power = crate::alignment::delta_power(&k_dot_s, n, box_size);
        Self {
            n,
            box_size,
            half,
            delta_power,
        }
    }

    /// Mode (i, j, k) of displacement component `a`, index (i·N + j)·N + k as in
    /// [`crate::field`]: from the half spectrum, or as its mirror's conjugate.
    pub fn mode(&self, a: usize, i: usize, j: usize, k: usize) -> Complex64 {
        let (n, nz) = (self.n, self.half.nz);
        if k < nz {
            let idx = (i * n + j) * nz + k;
            Complex64::new(self.half.re[a][idx], self.half.im[a][idx])
        } else {
            let idx = (((n - i) % n) * n + (n - j) % n) * nz + (n - k);
            Complex64::new(self.half.re[a][idx], -self.half.im[a][idx])
        }
    }

    /// The power of δ per |m|² and its mode count, for the measured spectrum.
    pub(crate) fn delta_power(&self) -> &[(f64, usize)] {
        &self.delta_power
    }

    /// The derivatives at `q` after top-hat smoothing with radius `radius` (Mpc/h).
    pub fn smoothed_at(&self, q: &[f64; 3], radius: f64) -> SmoothedDerivatives {
        self.smoothed_at_with(q, radius, true)
    }

    /// [`DisplacementField::smoothed_at`], with the third derivatives only when `third` (else
    /// they are NaN, and the sum costs about a third).
    pub fn smoothed_at_with(&self, q: &[f64; 3], radius: f64, third: bool) -> SmoothedDerivatives {
        self.smoothed_at_window(q, radius, Window::TopHat, third)
    }

    /// [`DisplacementField::smoothed_at_with`] with any [`Window`].
    pub fn smoothed_at_window(
        &self,
        q: &[f64; 3],
        radius: f64,
        window: Window,
        third: bool,
    ) -> SmoothedDerivatives {
        let n = self.n;
        let kf = 2.0 * std::f64::consts::PI / self.box_size;
        let mut grad = [[0.0; 3]; 3];
        let mut hess = [[[0.0; 3]; 3]; 3];
        for i in 0..n {
            let fi = frequency(i, n);
            for j in 0..n {
                let fj = frequency(j, n);
                for k in 0..n {
                    let fk = frequency(k, n);
                    if (fi, fj, fk) == (0, 0, 0) {
                        continue;
                    }
                    let kv = [fi as f64 * kf, fj as f64 * kf, fk as f64 * kf];
                    let k2 = kv[0] * kv[0] + kv[1] * kv[1] + kv[2] * kv[2];
                    let w = window.at(k2.sqrt() * radius);
                    let phase =
                        Complex64::from_polar(1.0, kv[0] * q[0] + kv[1] * q[1] + kv[2] * q[2]);
                    for a in 0..3 {
                        let s = self.mode(a, i, j, k) * phase * w;
                        for b in 0..3 {
                            // (i k_b) S_a, real part.
                            grad[a][b] += -kv[b] * s.im;
                            if third {
                                for c in 0..3 {
                                    // (i k_b)(i k_c) S_a = −k_b k_c S_a.
                                    hess[a][b][c] += -kv[b] * kv[c] * s.re;
                                }
                            }
                        }
                    }
                }
            }
        }
        let norm = 1.0 / (n * n * n) as f64;
        let gradient: Mat3 = std::array::from_fn(|a| {
            std::array::from_fn(|b| 0.5 * (grad[a][b] + grad[b][a]) * norm)
        });
        // A potential flow's third derivatives are symmetric in all three indices; the measured
        // ∂_b∂_c S_a is only symmetric in (b, c), so symmetrise over the other pairings too.
        let scale = if third { norm } else { f64::NAN };
        let h = hess.map(|m| m.map(|r| r.map(|v| v * scale)));
        let hessian: Tensor3 = std::array::from_fn(|a| {
            std::array::from_fn(|b| {
                std::array::from_fn(|c| {
                    (h[a][b][c] + h[b][a][c] + h[c][b][a] + h[a][c][b] + h[b][c][a] + h[c][a][b])
                        / 6.0
                })
            })
        });
        SmoothedDerivatives { gradient, hessian }
    }
}

/// A [`TophatEvaluation`] resolved for a given set of radii, by [`DisplacementField::plan`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SmoothingPlan {
    /// The exact sum per point.
    Exact,
    /// Radii in [`smallest_radius`, `largest_radius`] on the grid with `terms` Chebyshev
    /// radii, every other radius summed exactly.
    Grid {
        /// The smallest radius on the grid (Mpc/h).
        smallest_radius: f64,
        /// The largest radius on the grid (Mpc/h).
        largest_radius: f64,
        /// Chebyshev radii of the band.
        terms: usize,
    },
}

/// How [`DisplacementField::smoothed_many`] evaluates the smoothed derivatives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TophatEvaluation {
    /// The exact sum per point: O(N³) each.
    Exact,
    /// The grid for every radius of at least a lattice spacing (up to the largest band that
    /// [`grid::MAX_TERMS`] Chebyshev terms cover; exact sums beyond it).
    Grid,
    /// The grid for the band of the smallest radii and exact sums above it, split where the
    /// cost model says the whole is cheapest (all exact when that is).
    Auto,
}

/// Radii below this many lattice spacings are summed exactly: the window hardly smooths them.
const MIN_GRID_RADIUS: f64 = 1.0;

/// The cost model of the plan, in nanoseconds on one core (measured at 256³, see
/// [`DisplacementField::plan`]): an exact sum per mode of the half spectrum and halo, and per
/// grid term the FFT work per fine node and plane and the contraction per halo and plane.
const COST_EXACT_MODE: f64 = 12.0;
const COST_TERM_NODE: f64 = 2.0;
const COST_TERM_HALO_PLANE: f64 = 1300.0;

/// The 6 index pairs (b ≤ c) of the second derivatives, in storage order.
const PAIRS: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];

/// ∂_b S_a and ∂_b∂_c S_a (pairs as [`PAIRS`]) before symmetrisation, as the evaluations
/// accumulate them.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct RawDerivatives {
    g: [[f64; 3]; 3],
    h: [[f64; 6]; 3],
}

impl RawDerivatives {
    /// Adds one mode's z_a = S_a W e^{ik·q} (per component a) at wavevector `k`.
    #[inline]
    fn add_mode(&mut self, k: &[f64; 3], z: &[Complex64; 3], third: bool) {
        for a in 0..3 {
            for b in 0..3 {
                // Re(i k_b z) = −k_b Im z.
                self.g[a][b] -= k[b] * z[a].im;
            }
            if third {
                for (p, &(b, c)) in PAIRS.iter().enumerate() {
                    // Re(−k_b k_c z).
                    self.h[a][p] -= k[b] * k[c] * z[a].re;
                }
            }
        }
    }

    /// Adds a row's sums [Σ Re z, Σ kz Re z, Σ kz² Re z, Σ Im z, Σ kz Im z] for component `a`
    /// at the row's kx, ky.
    #[inline]
    fn add_row(&mut self, a: usize, kx: f64, ky: f64, s: &[f64; 5], third: bool) {
        self.g[a][0] -= kx * s[3];
        self.g[a][1] -= ky * s[3];
        self.g[a][2] -= s[4];
        if third {
            let h = &mut self.h[a];
            h[0] -= kx * kx * s[0];
            h[1] -= kx * ky * s[0];
            h[2] -= kx * s[1];
            h[3] -= ky * ky * s[0];
            h[4] -= ky * s[1];
            h[5] -= s[2];
        }
    }

    /// Adds a plane's contractions c (see [`grid`]) for component `a`, times `factor` (the
    /// plane's e^{i kz z} and the term's coefficient), at the plane's `kz`.
    #[inline]
    fn add_plane(&mut self, a: usize, c: &[Complex64; 6], factor: Complex64, kz: f64, third: bool) {
        let f: [Complex64; 6] = c.map(|v| v * factor);
        // ∂_z multiplies by i kz: Re(i kz v) = −kz Im v.
        self.g[a][0] += f[1].re;
        self.g[a][1] += f[2].re;
        self.g[a][2] -= kz * f[0].im;
        if third {
            let h = &mut self.h[a];
            h[0] += f[3].re;
            h[1] += f[4].re;
            h[2] -= kz * f[1].im;
            h[3] += f[5].re;
            h[4] -= kz * f[2].im;
            h[5] -= kz * kz * f[0].re;
        }
    }

    fn accumulate(&mut self, other: &Self) {
        for a in 0..3 {
            for b in 0..3 {
                self.g[a][b] += other.g[a][b];
            }
            for p in 0..6 {
                self.h[a][p] += other.h[a][p];
            }
        }
    }

    /// Symmetrised and scaled by `norm`; the third derivatives NaN unless `third`.
    fn smoothed(&self, norm: f64, third: bool) -> SmoothedDerivatives {
        let pair = |b: usize, c: usize| {
            PAIRS
                .iter()
                .position(|&p| p == (b.min(c), b.max(c)))
                .expect("every pair is listed")
        };
        let gradient: Mat3 = std::array::from_fn(|a| {
            std::array::from_fn(|b| 0.5 * (self.g[a][b] + self.g[b][a]) * norm)
        });
        let hessian: Tensor3 = std::array::from_fn(|a| {
            std::array::from_fn(|b| {
                std::array::from_fn(|c| {
                    if third {
                        (self.h[a][pair(b, c)] + self.h[b][pair(a, c)] + self.h[c][pair(a, b)])
                            / 3.0
                            * norm
                    } else {
                        f64::NAN
                    }
                })
            })
        });
        SmoothedDerivatives { gradient, hessian }
    }

    fn nan() -> SmoothedDerivatives {
        SmoothedDerivatives {
            gradient: [[f64::NAN; 3]; 3],
            hessian: [[[f64::NAN; 3]; 3]; 3],
        }
    }
}

/// W(|k|R) per squared integer wavenumber m² = 0 … 3(N/2)² of an N³ lattice (|k| = kf·√m²):
/// every mode's window is a lookup in it.
fn shell_windows(window: Window, kf: f64, n: usize, r: f64) -> Vec<f64> {
    let hn = n / 2;
    (0..=3 * hn * hn)
        .map(|m2| window.at(kf * (m2 as f64).sqrt() * r))
        .collect()
}

/// Counts finished work units and reports the fraction at most ~1000 times.
pub(crate) struct Tally<'a> {
    progress: &'a dyn Progress,
    done: AtomicUsize,
    total: usize,
}

impl Tally<'_> {
    fn step(&self) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if done.is_multiple_of(self.total.div_ceil(1000).max(1)) || done == self.total {
            self.progress
                .report("tophat", done as f64 / self.total.max(1) as f64);
        }
    }
}

impl DisplacementField {
    /// The side N of the lattice.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The box side (Mpc/h).
    pub fn box_size(&self) -> f64 {
        self.box_size
    }

    /// The unnormalised forward transform of displacement component `a` (Mpc/h), index
    /// (i·N + j)·N + k as in [`crate::field`], the modes of kz > N/2 made from their mirrors.
    pub fn full_modes(&self, a: usize) -> Vec<Complex64> {
        let n = self.n;
        (0..n * n * n)
            .map(|idx| self.mode(a, idx / (n * n), (idx / n) % n, idx % n))
            .collect()
    }

    /// [`DisplacementField::smoothed_at`] for many `(q, R)` at once, in input order, reporting
    /// stage `"tophat"`.
    ///
    /// Radii are used as |R| (the window is even); R = 0 gives the unsmoothed derivatives; a
    /// non-finite q or R gives NaN. An empty slice gives an empty result.
    ///
    /// # Errors
    /// [`Cancelled`] when `progress` asks to stop.
    pub fn smoothed_many(
        &self,
        points: &[([f64; 3], f64)],
        evaluation: TophatEvaluation,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        self.smoothed_many_with(points, evaluation, true, progress)
    }

    /// [`DisplacementField::smoothed_many`], with the third derivatives only when `third`
    /// (else they are NaN, and cheaper). The gradients are the same to the bit either way.
    ///
    /// # Errors
    /// As [`DisplacementField::smoothed_many`].
    pub fn smoothed_many_with(
        &self,
        points: &[([f64; 3], f64)],
        evaluation: TophatEvaluation,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        self.smoothed_many_window(points, Window::TopHat, evaluation, third, progress)
    }

    /// [`DisplacementField::smoothed_many_with`] with any [`Window`].
    ///
    /// # Errors
    /// As [`DisplacementField::smoothed_many`].
    pub fn smoothed_many_window(
        &self,
        points: &[([f64; 3], f64)],
        window: Window,
        evaluation: TophatEvaluation,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        let radii: Vec<f64> = points.iter().map(|&(_, r)| r).collect();
        let plan = self.plan_window(evaluation, &radii, window);
        self.smoothed_planned(points, window, plan, third, progress)
    }

    /// How [`DisplacementField::smoothed_many`] would evaluate points of these radii (all of
    /// them) with the top-hat; see [`DisplacementField::plan_window`].
    pub fn plan(&self, evaluation: TophatEvaluation, radii: &[f64]) -> SmoothingPlan {
        self.plan_window(evaluation, radii, Window::TopHat)
    }

    /// How [`DisplacementField::smoothed_many_window`] would evaluate points of these radii
    /// (all of them, non-finite ones included). The grid band starts at the smallest radius of
    /// at least one lattice spacing; its end is chosen among radii 10% apart: the largest that
    /// [`grid::MAX_TERMS`] terms cover for [`TophatEvaluation::Grid`], the cheapest by the cost
    /// model (terms × (FFT work + contractions) + exact sums above the band) for
    /// [`TophatEvaluation::Auto`].
    /// [`DisplacementField::smoothed_planned`] then evaluates any subset of the points as the
    /// whole set would, to the bit.
    pub fn plan_window(
        &self,
        evaluation: TophatEvaluation,
        radii: &[f64],
        window: Window,
    ) -> SmoothingPlan {
        if evaluation == TophatEvaluation::Exact {
            return SmoothingPlan::Exact;
        }
        let n = self.n;
        let spacing = self.box_size / n as f64;
        let mut on_grid: Vec<f64> = radii
            .iter()
            .map(|r| r.abs())
            .filter(|r| r.is_finite() && *r >= MIN_GRID_RADIUS * spacing)
            .collect();
        on_grid.sort_by(f64::total_cmp);
        let Some(&lo) = on_grid.first() else {
            return SmoothingPlan::Exact;
        };
        let largest = *on_grid.last().expect("not empty");
        let kf = 2.0 * std::f64::consts::PI / self.box_size;
        let k_max = kf * (n / 2) as f64 * 3f64.sqrt();
        let nz = (n / 2 + 1) as f64;
        let m_side = grid::fine_side(n, grid::SCHEME.sigma) as f64;
        let exact_halo = COST_EXACT_MODE * (n * n) as f64 * nz;
        let term = |in_band: usize| {
            3.0 * nz * (COST_TERM_NODE * m_side * m_side * m_side.log2())
                + COST_TERM_HALO_PLANE * nz * in_band as f64
        };
        let plan = |hi: f64, terms: usize| SmoothingPlan::Grid {
            smallest_radius: lo,
            largest_radius: hi,
            terms,
        };
        // The band ends tried: radii of the set 10% apart, up to the largest.
        let mut ends = vec![lo];
        while let Some(&last) = ends.last()
            && last < largest
        {
            let from = on_grid.partition_point(|&r| r <= last);
            ends.push(
                on_grid[from..]
                    .iter()
                    .copied()
                    .find(|&r| r >= last * 1.1)
                    .unwrap_or(largest),
            );
        }
        // Term counts grow with the band, so each search starts from the last count.
        let mut last = 2;
        let feasible = ends.iter().map_while(|&hi| {
            let terms = grid::terms_from(lo, hi, k_max, window, last)?;
            last = terms;
            Some((hi, terms))
        });
        if evaluation == TophatEvaluation::Grid {
            let (hi, terms) = feasible.last().expect("one radius is always feasible");
            return plan(hi, terms);
        }
        let mut best = (on_grid.len() as f64 * exact_halo, SmoothingPlan::Exact);
        for (hi, terms) in feasible {
            let in_band = on_grid.partition_point(|&r| r <= hi);
            let grid_cost = terms as f64 * term(in_band);
            if grid_cost >= best.0 {
                // Larger bands only cost more on the grid.
                break;
            }
            let cost = grid_cost + (on_grid.len() - in_band) as f64 * exact_halo;
            if cost < best.0 {
                best = (cost, plan(hi, terms));
            }
        }
        best.1
    }

    /// [`DisplacementField::smoothed_many_window`] as `plan` says: points whose radius lies in
    /// the plan's grid band on the grid, all others summed exactly.
    ///
    /// # Errors
    /// As [`DisplacementField::smoothed_many`].
    pub fn smoothed_planned(
        &self,
        points: &[([f64; 3], f64)],
        window: Window,
        plan: SmoothingPlan,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        let finite = |(q, r): &([f64; 3], f64)| r.is_finite() && q.iter().all(|x| x.is_finite());
        let (band, exact): (Vec<usize>, Vec<usize>) = match plan {
            SmoothingPlan::Grid {
                smallest_radius,
                largest_radius,
                ..
            } => (0..points.len()).partition(|&i| {
                let r = points[i].1.abs();
                finite(&points[i]) && r >= smallest_radius && r <= largest_radius
            }),
            SmoothingPlan::Exact => (Vec::new(), (0..points.len()).collect()),
        };
        let planes = if band.is_empty() { 0 } else { self.n / 2 + 1 };
        let tally = Tally {
            progress,
            done: AtomicUsize::new(0),
            total: planes + exact.len(),
        };
        let mut out = vec![RawDerivatives::nan(); points.len()];
        if points.is_empty() {
            return Ok(Vec::new());
        }
        let half = &self.half;
        if let SmoothingPlan::Grid {
            smallest_radius,
            largest_radius,
            terms,
        } = plan
            && !band.is_empty()
        {
            let sub: Vec<([f64; 3], f64)> = band.iter().map(|&i| points[i]).collect();
            let raw = grid::smoothed(
                self,
                half,
                &sub,
                (smallest_radius, largest_radius, terms),
                grid::SCHEME,
                window,
                third,
                &tally,
            )?;
            for (&i, r) in band.iter().zip(raw) {
                out[i] = r.smoothed(1.0, third);
            }
        }
        let sub: Vec<([f64; 3], f64)> = exact.iter().map(|&i| points[i]).collect();
        for (&i, d) in exact
            .iter()
            .zip(exact::sums(self, half, &sub, window, third, &tally)?)
        {
            out[i] = d;
        }
        Ok(out)
    }
}

/// Eigenvalues of a symmetric 3×3 matrix, descending (the trigonometric closed form).
pub fn symmetric_eigenvalues(m: &Mat3) -> [f64; 3] {
    let p1 = m[0][1].powi(2) + m[0][2].powi(2) + m[1][2].powi(2);
    let tr = m[0][0] + m[1][1] + m[2][2];
    if p1 == 0.0 {
        let mut e = [m[0][0], m[1][1], m[2][2]];
        e.sort_by(|a, b| b.total_cmp(a));
        return e;
    }
    let q = tr / 3.0;
    let p2 = (m[0][0] - q).powi(2) + (m[1][1] - q).powi(2) + (m[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let b: Mat3 = std::array::from_fn(|i| {
        std::array::from_fn(|j| (m[i][j] - if i == j { q } else { 0.0 }) / p)
    });
    let det = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1])
        - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
        + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
    let phi = (0.5 * det).clamp(-1.0, 1.0).acos() / 3.0;
    let e1 = q + 2.0 * p * phi.cos();
    let e3 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    [e1, tr - e1 - e3, e3]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plane wave S_x = ε sin(k x) smoothed by any window has ∂S_x/∂x = W(kR) ε k cos(k x),
    /// by the exact sum and on the grid; a Gaussian of the top-hat's mass has R_G³ (2π)^{3/2}
    /// = (4π/3) R³.
    #[test]
    fn a_plane_wave_is_damped_by_the_window_at_its_wavenumber() {
        let (n, l, m) = (32usize, 64.0, 3.0);
        let k = 2.0 * std::f64::consts::PI * m / l;
        let eps = 0.01;
        let s: Vec<[f64; 3]> = (0..n * n * n)
            .map(|i| {
                let x = (i / (n * n)) as f64 * l / n as f64;
                [eps * (k * x).sin(), 0.0, 0.0]
            })
            .collect();
        let field = DisplacementField::new(&s, n, l);
        let q = [5.3, 17.1, 40.9];
        for window in [Window::TopHat, Window::Gaussian] {
            for r in [3.0, 5.5] {
                let want = window.at(k * r) * eps * k * (k * q[0]).cos();
                let exact = field.smoothed_at_window(&q, r, window, false).gradient;
                assert!((exact[0][0] - want).abs() < 1e-12, "{window:?} {r}");
                assert!(exact[1][1].abs() < 1e-14 && exact[0][1].abs() < 1e-14);
                let grid = field
                    .smoothed_many_window(
                        &[(q, r)],
                        window,
                        TophatEvaluation::Grid,
                        false,
                        &crate::progress::NoProgress,
                    )
                    .unwrap()[0]
                    .gradient;
                assert!(
                    (grid[0][0] - want).abs() < 1e-4 * want.abs(),
                    "{window:?} {r}"
                );
            }
        }
        let (r, rg) = (2.0f64, Window::Gaussian.radius_of_equal_mass(2.0));
        let pi = std::f64::consts::PI;
        assert!(((2.0 * pi).powf(1.5) * rg.powi(3) - 4.0 * pi / 3.0 * r.powi(3)).abs() < 1e-12);
        assert_eq!(Window::TopHat.radius_of_equal_mass(r), r);
    }

    fn relative_errors(
        got: &[SmoothedDerivatives],
        want: &[SmoothedDerivatives],
    ) -> (Vec<f64>, Vec<f64>) {
        let flat = |d: &SmoothedDerivatives| {
            let g: Vec<f64> = d.gradient.iter().flatten().copied().collect();
            let h: Vec<f64> = d.hessian.iter().flatten().flatten().copied().collect();
            (g, h)
        };
        let rel = |a: &[f64], b: &[f64]| {
            let diff: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
            let norm: f64 = b.iter().map(|y| y * y).sum();
            (diff / norm).sqrt()
        };
        got.iter()
            .zip(want)
            .map(|(g, w)| {
                let ((gg, gh), (wg, wh)) = (flat(g), flat(w));
                (rel(&gg, &wg), rel(&gh, &wh))
            })
            .unzip()
    }

    fn summary(mut e: Vec<f64>) -> String {
        e.sort_by(f64::total_cmp);
        let at = |p: f64| e[((e.len() - 1) as f64 * p).round() as usize];
        format!("{:.1e} / {:.1e} / {:.1e}", at(0.5), at(0.99), at(1.0))
    }

    /// A τCDM displacement on 64³ in a 37.5 Mpc/h box (the lattice spacing of 256³ in 150
    /// Mpc/h).
    fn tau_cdm_field(n: usize, box_size: f64, seed: u64) -> DisplacementField {
        use crate::synth::ic::{displacement_from_density, gaussian_field_k};
        let spectrum = crate::spectrum::PowerSpectrum::tau_cdm();
        let delta = gaussian_field_k(n, box_size, seed, |k| spectrum.power(k));
        let s = displacement_from_density(&delta, n, box_size);
        let disp: Vec<[f64; 3]> = (0..n * n * n)
            .map(|i| [s[0][i], s[1][i], s[2][i]])
            .collect();
        DisplacementField::new(&disp, n, box_size)
    }

    fn reference(
        field: &DisplacementField,
        points: &[([f64; 3], f64)],
        window: Window,
    ) -> Vec<SmoothedDerivatives> {
        use rayon::prelude::*;
        points
            .par_iter()
            .map(|(q, r)| field.smoothed_at_window(q, *r, window, true))
            .collect()
    }

    /// The error table of [`grid`]'s documentation (run by hand:
    /// `cargo test --release -p ttt-core tophat::tests::grid_error_table -- --ignored --nocapture`).
    #[test]
    #[ignore = "a measurement, ~1 min"]
    fn grid_error_table() {
        use rand::{Rng, SeedableRng};
        let (n, box_size) = (64, 37.5);
        let field = tau_cdm_field(n, box_size, 7);
        let spacing = box_size / n as f64;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for (lo, hi) in [(2.9f64, 8.9f64), (2.9, 30.0)] {
            let points: Vec<([f64; 3], f64)> = (0..400)
                .map(|_| {
                    let r = spacing * (lo.ln() + rng.random::<f64>() * (hi / lo).ln()).exp();
                    ([0; 3].map(|_| rng.random::<f64>() * box_size), r)
                })
                .collect();
            let t = std::time::Instant::now();
            let want = reference(&field, &points, Window::TopHat);
            println!("R {lo}–{hi}: reference {:.1} s", t.elapsed().as_secs_f64());
            let t = std::time::Instant::now();
            let exact = field
                .smoothed_many(
                    &points,
                    TophatEvaluation::Exact,
                    &crate::progress::NoProgress,
                )
                .unwrap();
            let (g, h) = relative_errors(&exact, &want);
            let secs = t.elapsed().as_secs_f64();
            println!(
                "  exact ({secs:.2} s): grad {} | third {}",
                summary(g),
                summary(h)
            );
            let (rlo, rhi) = points.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
            let k_max = 2.0 * std::f64::consts::PI / box_size * (n / 2) as f64 * 3f64.sqrt();
            let terms = grid::terms_from(rlo, rhi, k_max, Window::TopHat, 2).unwrap();
            let half = &field.half;
            for (sigma, width) in [
                (1.25, 8),
                (1.25, 10),
                (1.25, 12),
                (1.25, 14),
                (1.5, 8),
                (1.5, 10),
                (2.0, 8),
            ] {
                let t = std::time::Instant::now();
                let tally = Tally {
                    progress: &crate::progress::NoProgress,
                    done: AtomicUsize::new(0),
                    total: 1,
                };
                let raw = grid::smoothed(
                    &field,
                    half,
                    &points,
                    (rlo, rhi, terms),
                    grid::Scheme { sigma, width },
                    Window::TopHat,
                    true,
                    &tally,
                )
                .unwrap();
                let got: Vec<SmoothedDerivatives> =
                    raw.iter().map(|r| r.smoothed(1.0, true)).collect();
                let (g, h) = relative_errors(&got, &want);
                let secs = t.elapsed().as_secs_f64();
                println!(
                    "  grid σ {sigma} w {width}, {terms} terms ({secs:.2} s): grad {} | third {}",
                    summary(g),
                    summary(h)
                );
            }
        }
    }

    /// The fast exact sums are the reference's sum, reordered: equal to rounding, on even and
    /// odd lattices, for both windows, with points across the periodic boundary.
    #[test]
    fn the_fast_exact_sums_are_the_reference() {
        use rand::{Rng, SeedableRng};
        for (n, box_size) in [(16, 10.0), (15, 9.0)] {
            let field = tau_cdm_field(n, box_size, 5);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let mut points: Vec<([f64; 3], f64)> = (0..9)
                .map(|_| {
                    (
                        [0; 3].map(|_| rng.random_range(-box_size..2.0 * box_size)),
                        rng.random_range(0.0..4.0),
                    )
                })
                .collect();
            points.push(([0.0; 3], 0.0));
            for window in [Window::TopHat, Window::Gaussian] {
                let want = reference(&field, &points, window);
                let got = field
                    .smoothed_many_window(
                        &points,
                        window,
                        TophatEvaluation::Exact,
                        true,
                        &crate::progress::NoProgress,
                    )
                    .unwrap();
                let (g, h) = relative_errors(&got, &want);
                let worst = g.iter().chain(&h).fold(0.0f64, |a, &b| a.max(b));
                assert!(worst < 1e-12, "n = {n}, {window:?}: {worst:e}");
            }
        }
    }

    /// The grid meets the bar against the reference at random points and radii, on an
    /// even and an odd lattice, with the third derivatives; the gradients alone are the same
    /// bits.
    #[test]
    fn the_grid_matches_the_reference() {
        use rand::{Rng, SeedableRng};
        for (n, box_size) in [(32, 18.75), (27, 15.0)] {
            let field = tau_cdm_field(n, box_size, 11);
            let spacing = box_size / n as f64;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
            let points: Vec<([f64; 3], f64)> = (0..40)
                .map(|_| {
                    let r = spacing * rng.random_range(2.9..6.0);
                    (
                        [0; 3].map(|_| rng.random_range(-box_size..2.0 * box_size)),
                        r,
                    )
                })
                .collect();
            // The whole band on the grid (the cost model alone would sum most of it exactly).
            let (lo, hi) = points.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
            let k_max = 2.0 * std::f64::consts::PI / box_size * (n / 2) as f64 * 3f64.sqrt();
            let terms = grid::terms_from(lo, hi, k_max, Window::TopHat, 2).unwrap();
            assert!(terms > 4, "{terms}");
            let plan = SmoothingPlan::Grid {
                smallest_radius: lo,
                largest_radius: hi,
                terms,
            };
            let run = |third| {
                field
                    .smoothed_planned(
                        &points,
                        Window::TopHat,
                        plan,
                        third,
                        &crate::progress::NoProgress,
                    )
                    .unwrap()
            };
            let want = reference(&field, &points, Window::TopHat);
            let got = run(true);
            let (g, h) = relative_errors(&got, &want);
            let max = |e: &[f64]| e.iter().fold(0.0f64, |a, &b| a.max(b));
            assert!(
                max(&g) < 1e-7 && max(&h) < 1e-5,
                "n = {n}: {} | {}",
                max(&g),
                max(&h)
            );
            for (a, b) in run(false).iter().zip(&got) {
                assert_eq!(a.gradient, b.gradient);
                assert!(a.hessian.iter().flatten().flatten().all(|v| v.is_nan()));
            }
        }
    }

    /// The kernel's closed-form transform is its Fourier integral, and φ′, φ″ its derivatives.
    #[test]
    fn the_kernel_transform_and_derivatives_are_right() {
        let k = grid::Kernel::new(12, 1.25);
        let (x, w) = crate::numerics::gauss_legendre(200);
        let half = k.width as f64 / 2.0;
        for xi in [0.0, 0.7, 2.0, 2.5] {
            let integral: f64 = x
                .iter()
                .zip(&w)
                .map(|(t, wt)| wt * half * k.at(half * t)[0] * (xi * half * t).cos())
                .sum();
            let closed = k.transform(xi);
            assert!(
                (integral - closed).abs() < 1e-12 * closed.abs().max(1e-3),
                "{xi}"
            );
        }
        for t in [-5.9, -3.1, 0.0, 0.4, 2.2, 5.99] {
            let h = 1e-5;
            let [_, d1, d2] = k.at(t);
            let fd1 = (k.at(t + h)[0] - k.at(t - h)[0]) / (2.0 * h);
            let fd2 = (k.at(t + h)[1] - k.at(t - h)[1]) / (2.0 * h);
            assert!((d1 - fd1).abs() < 1e-7, "{t}: {d1} {fd1}");
            assert!((d2 - fd2).abs() < 1e-6, "{t}: {d2} {fd2}");
        }
        assert_eq!(k.at(6.01), [0.0; 3]);
    }

    /// The Chebyshev interpolation reproduces a polynomial of lower degree and hits its nodes.
    #[test]
    fn chebyshev_interpolation_is_exact_for_polynomials() {
        let (lo, hi, m) = (2.0, 7.0, 6);
        let nodes = grid::chebyshev_radii(lo, hi, m);
        let p = |r: f64| 1.0 - 0.3 * r + 0.02 * r.powi(3) - 1e-3 * r.powi(5);
        for r in [2.0, 3.3, 5.0, 7.0] {
            let l = grid::lagrange_at(lo, hi, m, r);
            let v: f64 = l.iter().zip(&nodes).map(|(a, x)| a * p(*x)).sum();
            assert!((v - p(r)).abs() < 1e-12, "{r}");
        }
        let l = grid::lagrange_at(lo, hi, m, nodes[2]);
        assert_eq!(l[2], 1.0);
        assert!(grid::terms_from(3.0, 3.0, 10.0, Window::TopHat, 2) == Some(1));
    }

    #[test]
    fn eigenvalues_of_a_rotated_diagonal_matrix() {
        let (c, s) = (0.6f64.cos(), 0.6f64.sin());
        let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let d = [3.0, -1.0, 0.5];
        let m: Mat3 = std::array::from_fn(|i| {
            std::array::from_fn(|j| (0..3).map(|k| r[i][k] * d[k] * r[j][k]).sum())
        });
        let e = symmetric_eigenvalues(&m);
        for (got, want) in e.iter().zip([3.0, 0.5, -1.0]) {
            assert!((got - want).abs() < 1e-12, "{e:?}");
        }
        assert_eq!(
            symmetric_eigenvalues(&[[1.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 2.0]]),
            [5.0, 2.0, 1.0]
        );
    }
}
