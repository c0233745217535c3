//! Method 1 of the paper (standard TTT): the deformation tensor of the linear displacement
//! field at the proto-halo's centre, top-hat smoothed at the halo's own radius.
//!
//! The displacement S(q) = x_IC − q of every lattice particle is transformed once; the
//! smoothed derivatives at any point q̄ are then exact Fourier sums,
//! ∂_j S_i(q̄) = N⁻³ Re Σ_k W(kR) (i k_j) S_i(k) e^{ik·q̄}, and likewise the second derivatives.
//! Every mode but k = 0 is summed, Nyquist ones included, and the real part taken. The gradient
//! is symmetrised (the deformation tensor of a potential flow is symmetric) and the second
//! derivatives symmetrised over all three indices (those of a potential's third derivatives).
//!
//! [`DisplacementField::smoothed_at`] evaluates that sum directly: O(N³) per point, the
//! reference. [`DisplacementField::smoothed_many`] serves a whole halo catalogue at once; its
//! [`TophatEvaluation::Grid`] mode smooths on the grid instead, one radius of a log-spaced set
//! at a time: the 16 real fields (6 gradient, 10 third-derivative components) are packed two per
//! complex inverse FFT, each Hermitian-projected first (the real part of the exact sum is the
//! inverse FFT of (F(k) + F*(−k))/2; without the projection the Nyquist planes would leak one
//! packed field into the other). Points are sampled with quintic B-splines (the prefilter is a
//! division in Fourier space, so free) on a grid twice as fine, built as 8 coarse transforms
//! shifted by half a cell — memory stays at the stored field plus 2.5 complex N³ buffers — and
//! combined across the 8 nearest radii by Lagrange interpolation in ln R. On grid points at a
//! radius of the set the result equals the exact sum to rounding. The set starts at the
//! smallest radius of the points; [`DisplacementField::plan`] fixes it (and resolves
//! [`TophatEvaluation::Auto`]) for the whole set in advance, so that any subset of the points,
//! a range of haloes, evaluates to the same bits as within the whole.
//!
//! Why not tricubic Lagrange on the lattice: the top-hat window falls off only as (kR)⁻², so
//! much of the third derivatives' signal sits near Nyquist, where no local stencil on the
//! lattice works (4³ Lagrange: errors 6e-3 on the gradient, 6e-2 on the third derivatives,
//! median; 8³ B-splines without oversampling are barely better). With oversampling the spatial
//! error drops to ≲1e-4 and the radius spacing dominates.
//!
//! Errors of the default scheme versus the ratio (τCDM on 64³ in a 37.5 Mpc/h box, the lattice
//! spacing of 256³ in 150 Mpc/h; 400 random points with R log-uniform in 2.9–8.9 spacings;
//! ‖grid − exact‖ / ‖exact‖ per tensor, median / 99th percentile / maximum; the
//! `grid_error_table` test prints them):
//!
//! | ratio | gradient | third derivatives |
//! |---|---|---|
//! | 1.03 | 7e-6 / 3e-5 / 6e-5 | 7e-5 / 2e-4 / 3e-4 |
//! | 1.05 | 1e-5 / 9e-5 / 1.4e-4 | 1e-4 / 1.3e-3 / 2.1e-3 |
//! | 1.1 | 2e-4 / 3.5e-3 / 5e-3 | 2e-3 / 4e-2 / 8e-2 |
//! | 1.2 | 4e-3 / 3e-2 / 4e-2 | 4e-2 / 0.25 / 0.3 |
//! | 1.3 | 1.2e-2 / 6e-2 / 0.1 | 0.1 / 0.4 / 0.6 |
//!
//! The ln R interpolation fails fast above 1.05 because W(kR) oscillates with period 2π/k in R:
//! near Nyquist that is two lattice spacings, so the radius step must stay below about half a
//! spacing at the largest radius.
//!
//! Costs on 2 cores: the exact sum takes 80 ns per point and mode. The grid mode costs 64
//! FFTs per radius (8 pairs × 8 shifts), whatever the number of points: 151 s and 187 MB peak
//! for 2000 haloes of 100–3000 particles on 128³ (31 radii; exact: 340 s); for 256³ about
//! 25 min and 1.5 GB, against about 2 h exact for 5000 haloes.

use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use crate::field::{Fft3, frequency};
use crate::progress::{Cancelled, Progress};
use crate::spectrum::tophat_window;

use super::tensors::{Mat3, Tensor3};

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
    modes: [Vec<Complex64>; 3],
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
        let modes = [0, 1, 2].map(|d| {
            let mut c: Vec<Complex64> = s.iter().map(|v| Complex64::new(v[d], 0.0)).collect();
            fft.forward(&mut c);
            c
        });
        Self { n, box_size, modes }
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
                    let idx = (i * n + j) * n + k;
                    let phase =
                        Complex64::from_polar(1.0, kv[0] * q[0] + kv[1] * q[1] + kv[2] * q[2]);
                    for a in 0..3 {
                        let s = self.modes[a][idx] * phase * w;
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

/// A [`TophatEvaluation`] resolved for a given set of points, by
/// [`DisplacementField::plan`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SmoothingPlan {
    /// The exact sum per point.
    Exact,
    /// The grid evaluation on the radii `smallest_radius · radius_ratio^m`.
    Grid {
        /// Ratio of neighbouring smoothing radii (> 1).
        radius_ratio: f64,
        /// The smallest radius of the set (Mpc/h); infinite when no point is on the grid.
        smallest_radius: f64,
    },
}

/// How [`DisplacementField::smoothed_many`] evaluates the smoothed derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TophatEvaluation {
    /// [`DisplacementField::smoothed_at`] per point: O(N³) each, the reference.
    Exact,
    /// Smoothing on the grid for log-spaced radii with this ratio between neighbours, then
    /// interpolation in space and ln R (see the module documentation for the errors).
    ///
    /// # Panics
    /// [`DisplacementField::smoothed_many`] panics unless the ratio is finite and above 1.
    Grid {
        /// Ratio of neighbouring smoothing radii (> 1); smaller is more accurate and slower.
        radius_ratio: f64,
    },
    /// [`TophatEvaluation::Exact`] for at most [`TophatEvaluation::AUTO_EXACT_MAX_POINTS`]
    /// points, else [`TophatEvaluation::Grid`] with [`TophatEvaluation::DEFAULT_RADIUS_RATIO`]:
    /// whichever is cheaper, preferring the exact sum.
    Auto,
}

impl TophatEvaluation {
    /// The radius ratio of [`TophatEvaluation::Auto`]: relative errors below 2e-4 on the
    /// gradient and 3e-3 on the third derivatives for a τCDM field (module documentation).
    pub const DEFAULT_RADIUS_RATIO: f64 = 1.05;

    /// Points up to which [`TophatEvaluation::Auto`] sums exactly. Both costs scale as N³ (the
    /// grid's with a log): on 2 cores the exact sum took 25 ns per point and mode (734 haloes on
    /// 128³ in 38 s) and the grid 95–151 s on 128³ (depending on the range of radii, not on the
    /// number of points), so they cross near 2000–3000 points.
    pub const AUTO_EXACT_MAX_POINTS: usize = 2500;
}

/// Nodes per axis of the spatial B-spline stencil (degree STENCIL − 1) on the oversampled grid.
const STENCIL: usize = 6;

/// Spatial oversampling of the grid evaluation (1 or 2).
const OVERSAMPLE: usize = 2;

/// Nodes of the Lagrange stencil in ln R (also what bounds a spec's radius count).
pub const RADIUS_STENCIL: usize = 8;

/// The widest spatial stencil the grid code supports (wider ones were measured, see above).
const MAX_STENCIL: usize = 8;

/// Radii below this many lattice spacings are summed exactly even in grid mode: such windows
/// hardly smooth, so the spatial interpolation of the grid would not be accurate.
const MIN_GRID_RADIUS: f64 = 1.0;

/// The 16 independent real components: 6 of the symmetric gradient, 10 of the fully symmetric
/// third derivatives.
const GRADIENT_PAIRS: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
const HESSIAN_TRIPLES: [(usize, usize, usize); 10] = [
    (0, 0, 0),
    (0, 0, 1),
    (0, 0, 2),
    (0, 1, 1),
    (0, 1, 2),
    (0, 2, 2),
    (1, 1, 1),
    (1, 1, 2),
    (1, 2, 2),
    (2, 2, 2),
];
const COMPONENTS: usize = GRADIENT_PAIRS.len() + HESSIAN_TRIPLES.len();

/// Component `c` of the Fourier factor (without the window) at wavevector `kv` for the
/// displacement modes `s`: i(k_b S_a + k_a S_b)/2 for the gradient, −(k_b k_c S_a + k_a k_c S_b
/// + k_a k_b S_c)/3 for the third derivatives (the symmetrisations of `smoothed_at`).
#[inline]
fn component_factor(c: usize, kv: &[f64; 3], s: &[Complex64; 3]) -> Complex64 {
    if c < GRADIENT_PAIRS.len() {
        let (a, b) = GRADIENT_PAIRS[c];
        let v = (s[a] * kv[b] + s[b] * kv[a]) * 0.5;
        Complex64::new(-v.im, v.re)
    } else {
        let (a, b, d) = HESSIAN_TRIPLES[c - GRADIENT_PAIRS.len()];
        -(s[a] * (kv[b] * kv[d]) + s[b] * (kv[a] * kv[d]) + s[d] * (kv[a] * kv[b])) / 3.0
    }
}

/// Index into the 16 components of gradient element (a, b).
fn gradient_component(a: usize, b: usize) -> usize {
    let (a, b) = (a.min(b), a.max(b));
    GRADIENT_PAIRS
        .iter()
        .position(|&p| p == (a, b))
        .expect("every pair is listed")
}

/// Index into the 16 components of third-derivative element (a, b, c).
fn hessian_component(a: usize, b: usize, c: usize) -> usize {
    let mut t = [a, b, c];
    t.sort_unstable();
    GRADIENT_PAIRS.len()
        + HESSIAN_TRIPLES
            .iter()
            .position(|&p| p == (t[0], t[1], t[2]))
            .expect("every triple is listed")
}

fn from_components(v: &[f64; COMPONENTS]) -> SmoothedDerivatives {
    SmoothedDerivatives {
        gradient: std::array::from_fn(|a| std::array::from_fn(|b| v[gradient_component(a, b)])),
        hessian: std::array::from_fn(|a| {
            std::array::from_fn(|b| std::array::from_fn(|c| v[hessian_component(a, b, c)]))
        }),
    }
}

/// Lagrange weights at fraction `f` ∈ [0, 1) for the `width` (even) nodes −(width/2 − 1), …,
/// width/2; entries from `width` on are zero. At f = 0 the weights are exactly (0, …, 1, …, 0),
/// so grid points and radii of the set are reproduced bit for bit.
fn lagrange_weights(width: usize, f: f64) -> [f64; MAX_STENCIL] {
    let lo = 1 - (width as i64) / 2;
    std::array::from_fn(|o| {
        if o >= width {
            return 0.0;
        }
        let xo = (lo + o as i64) as f64;
        (0..width)
            .filter(|&p| p != o)
            .map(|p| {
                let xp = (lo + p as i64) as f64;
                (f - xp) / (xo - xp)
            })
            .product()
    })
}

/// One point's share of the grid evaluation: where it sits among the grid nodes.
struct GridPoint {
    /// Output slot.
    slot: usize,
    /// Per axis and node class (the parity of an oversampled node): the first coarse node
    /// (periodic index) and the weights of the consecutive nodes of that class.
    base: [[usize; 2]; 3],
    weights: [[[f64; MAX_STENCIL]; 2]; 3],
}

/// Parameters of the grid evaluation.
#[derive(Debug, Clone, Copy)]
struct GridScheme {
    /// Log-spacing of the radii.
    ratio: f64,
    /// Nodes of the Lagrange stencil in ln R (even).
    radius_width: usize,
    /// Nodes per axis of the B-spline stencil (even; degree `width − 1`).
    width: usize,
    /// Spatial oversampling (1 or 2): 2 evaluates the band-limited field on a grid twice as fine,
    /// as 8 coarse transforms shifted by half a cell, so memory does not grow.
    oversample: usize,
}

/// Counts finished work units and reports the fraction at most ~1000 times.
struct Tally<'a> {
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

    /// The unnormalised forward transforms of the three displacement components (Mpc/h),
    /// index (i·N + j)·N + k as in [`crate::field`].
    pub fn modes(&self) -> &[Vec<Complex64>; 3] {
        &self.modes
    }

    /// [`DisplacementField::smoothed_at`] for many `(q, R)` at once, in input order, reporting
    /// stage `"tophat"`.
    ///
    /// Radii are used as |R| (the window is even); R = 0 gives the unsmoothed derivatives. In
    /// grid mode, radii below one lattice spacing are summed exactly (the grid cannot
    /// interpolate such barely smoothed fields accurately) and a non-finite q or R gives NaN,
    /// as the exact sum would. An empty slice gives an empty result.
    ///
    /// # Errors
    /// [`Cancelled`] when `progress` asks to stop (checked per point and per FFT).
    ///
    /// # Panics
    /// For [`TophatEvaluation::Grid`] with a ratio that is not finite and above 1.
    pub fn smoothed_many(
        &self,
        points: &[([f64; 3], f64)],
        evaluation: TophatEvaluation,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        self.smoothed_many_with(points, evaluation, true, progress)
    }

    /// [`DisplacementField::smoothed_many`], with the third derivatives only when `third`
    /// (else they are NaN): the gradients alone take 3 of the 8 transforms per radius and node
    /// class on the grid, and about a third of each exact sum. The gradients are the same to
    /// the bit either way.
    ///
    /// # Errors
    /// As [`DisplacementField::smoothed_many`].
    ///
    /// # Panics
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

    /// [`DisplacementField::smoothed_many_with`] with any [`Window`]. The grid scheme's errors
    /// were measured for the top-hat; the Gaussian, smooth in R and free of the top-hat's
    /// (kR)⁻² tail, interpolates at least as well.
    ///
    /// # Errors
    /// As [`DisplacementField::smoothed_many`].
    ///
    /// # Panics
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
        let plan = self.plan(evaluation, &radii);
        self.smoothed_planned(points, window, plan, third, progress)
    }

    /// How [`DisplacementField::smoothed_many_window`] would evaluate points of these radii
    /// (all of them, non-finite ones included): [`TophatEvaluation::Auto`] resolved by their
    /// number, and in grid mode the radius set fixed by the smallest radius of at least one
    /// lattice spacing. [`DisplacementField::smoothed_planned`] then evaluates any subset of
    /// the points as the whole set would, to the bit.
    ///
    /// # Panics
    /// For [`TophatEvaluation::Grid`] with a ratio that is not finite and above 1.
    pub fn plan(&self, evaluation: TophatEvaluation, radii: &[f64]) -> SmoothingPlan {
        let evaluation = match evaluation {
            TophatEvaluation::Auto if radii.len() <= TophatEvaluation::AUTO_EXACT_MAX_POINTS => {
                TophatEvaluation::Exact
            }
            TophatEvaluation::Auto => TophatEvaluation::Grid {
                radius_ratio: TophatEvaluation::DEFAULT_RADIUS_RATIO,
            },
            e => e,
        };
        match evaluation {
            TophatEvaluation::Grid { radius_ratio } => {
                assert!(
                    radius_ratio.is_finite() && radius_ratio > 1.0,
                    "radius ratio {radius_ratio} must be finite and above 1"
                );
                let spacing = self.box_size / self.n as f64;
                let smallest_radius = radii
                    .iter()
                    .map(|r| r.abs())
                    .filter(|r| r.is_finite() && *r >= MIN_GRID_RADIUS * spacing)
                    .fold(f64::INFINITY, f64::min);
                SmoothingPlan::Grid {
                    radius_ratio,
                    smallest_radius,
                }
            }
            _ => SmoothingPlan::Exact,
        }
    }

    /// [`DisplacementField::smoothed_many_window`] as `plan` says.
    ///
    /// # Errors
    /// As [`DisplacementField::smoothed_many`].
    ///
    /// # Panics
    /// In grid mode, for a finite radius of at least one lattice spacing below the plan's
    /// smallest one.
    pub fn smoothed_planned(
        &self,
        points: &[([f64; 3], f64)],
        window: Window,
        plan: SmoothingPlan,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        match plan {
            SmoothingPlan::Grid {
                radius_ratio,
                smallest_radius,
            } => self.smoothed_grid(
                points,
                GridScheme {
                    ratio: radius_ratio,
                    radius_width: RADIUS_STENCIL,
                    width: STENCIL,
                    oversample: OVERSAMPLE,
                },
                smallest_radius,
                window,
                third,
                progress,
            ),
            _ => {
                let tally = Tally {
                    progress,
                    done: AtomicUsize::new(0),
                    total: points.len(),
                };
                self.smoothed_exact(points, window, third, &tally)
            }
        }
    }

    fn smoothed_exact(
        &self,
        points: &[([f64; 3], f64)],
        window: Window,
        third: bool,
        tally: &Tally<'_>,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        points
            .par_iter()
            .with_max_len(1)
            .map(|(q, r)| {
                tally.progress.check()?;
                let d = self.smoothed_at_window(q, *r, window, third);
                tally.step();
                Ok(d)
            })
            .collect()
    }

    /// The grid evaluation.
    fn smoothed_grid(
        &self,
        points: &[([f64; 3], f64)],
        scheme: GridScheme,
        r_min: f64,
        window: Window,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
        // Components are transformed in pairs; the gradient's six come first.
        let pairs = if third {
            COMPONENTS / 2
        } else {
            GRADIENT_PAIRS.len() / 2
        };
        let GridScheme {
            ratio,
            radius_width,
            width,
            oversample,
        } = scheme;
        debug_assert!(width.is_multiple_of(2) && (2..=MAX_STENCIL).contains(&width));
        debug_assert!(radius_width.is_multiple_of(2) && (2..=MAX_STENCIL).contains(&radius_width));
        debug_assert!(oversample == 1 || oversample == 2);
        let n = self.n;
        let spacing = self.box_size / n as f64;
        let nan = from_components(&[f64::NAN; COMPONENTS]);
        let mut out = vec![nan; points.len()];
        let (mut exact, mut grid) = (Vec::new(), Vec::new());
        for (slot, (q, r)) in points.iter().enumerate() {
            let r = r.abs();
            if !(r.is_finite() && q.iter().all(|x| x.is_finite())) {
                continue;
            }
            if r < MIN_GRID_RADIUS * spacing {
                exact.push(slot);
            } else {
                grid.push(slot);
            }
        }

        // Radius nodes: node m is r_min·ratio^(m − below), so the smallest radius is a node
        // exactly and every point has `below` nodes under it for the stencil in ln R.
        let below = radius_width / 2 - 1;
        assert!(
            grid.iter().all(|&s| points[s].1.abs() >= r_min),
            "a radius below the smallest {r_min} of the plan"
        );
        let h = ratio.ln();
        let mut per_radius: Vec<Vec<(usize, f64)>> = Vec::new();
        let mut located = Vec::with_capacity(grid.len());
        let fine = n * oversample;
        let per_class = width / oversample;
        for (g, &slot) in grid.iter().enumerate() {
            let (q, r) = points[slot];
            let t = (r.abs() / r_min).ln() / h;
            let j = t.floor();
            let w = lagrange_weights(radius_width, t - j);
            for (o, &wo) in w.iter().take(radius_width).enumerate() {
                if wo != 0.0 {
                    let m = j as usize + o;
                    if per_radius.len() <= m {
                        per_radius.resize_with(m + 1, Vec::new);
                    }
                    per_radius[m].push((g, wo));
                }
            }
            let mut base = [[0; 2]; 3];
            let mut weights = [[[0.0; MAX_STENCIL]; 2]; 3];
            for d in 0..3 {
                let u = (q[d] * oversample as f64 / spacing).rem_euclid(fine as f64);
                let fl = u.floor();
                // rem_euclid can round up to exactly `fine` for tiny negative inputs.
                let first = ((fl as usize) % fine + fine - (width / 2 - 1)) % fine;
                let all = bspline_weights(width, u - fl);
                for (o, &wo) in all.iter().take(width).enumerate() {
                    let node = (first + o) % fine;
                    let class = node % oversample;
                    if o < oversample {
                        base[d][class] = node / oversample;
                    }
                    weights[d][class][o / oversample] = wo;
                }
            }
            located.push(GridPoint {
                slot,
                base,
                weights,
            });
        }
        let radii: Vec<usize> = (0..per_radius.len())
            .filter(|&m| !per_radius[m].is_empty())
            .collect();
        let shifts = oversample.pow(3);
        let tally = Tally {
            progress,
            done: AtomicUsize::new(0),
            total: radii.len() * pairs * shifts + exact.len(),
        };

        let fft = Fft3::new(n);
        let kf = 2.0 * std::f64::consts::PI / self.box_size;
        let norm = 1.0 / (n * n * n) as f64;
        // The B-spline prefilter per axis, on the (possibly oversampled) grid.
        let prefilter: Vec<f64> = (0..n)
            .map(|i| {
                let theta = 2.0 * std::f64::consts::PI * frequency(i, n) as f64 / fine as f64;
                1.0 / bspline_symbol(width, theta)
            })
            .collect();
        let mut acc = vec![[0.0; COMPONENTS]; located.len()];
        let mut weights = Vec::new();
        let mut buf = Vec::new();
        let mut lines = Vec::new();
        for &m in &radii {
            progress.check()?;
            let radius = r_min * ratio.powi(m as i32 - below as i32);
            weights.resize(n * n * n, 0.0);
            weights
                .par_chunks_mut(n * n)
                .enumerate()
                .for_each(|(i, plane)| {
                    let fi = frequency(i, n) as f64;
                    for j in 0..n {
                        let fj = frequency(j, n) as f64;
                        for k in 0..n {
                            let fk = frequency(k, n) as f64;
                            let kmag = kf * (fi * fi + fj * fj + fk * fk).sqrt();
                            plane[j * n + k] = window.at(kmag * radius)
                                * prefilter[i]
                                * prefilter[j]
                                * prefilter[k];
                        }
                    }
                });
            for shift in 0..shifts {
                let class = [shift / 4 % 2, shift / 2 % 2, shift % 2].map(|c| c % oversample);
                // The field at the nodes of this class: the transform of the Hermitian projection
                // of F(k) e^{ik·δ}, δ the class's offset, with the exact sum's own frequencies
                // (−N/2 on the Nyquist planes), so that even off the lattice the nodes carry the
                // exact sum's real part.
                let phases: [Vec<Complex64>; 3] = class.map(|c| {
                    (0..n)
                        .map(|i| {
                            let x =
                                2.0 * std::f64::consts::PI * (frequency(i, n) * c as i64) as f64
                                    / fine as f64;
                            Complex64::from_polar(1.0, x)
                        })
                        .collect()
                });
                let samplers: Vec<&GridPoint> =
                    per_radius[m].iter().map(|&(g, _)| &located[g]).collect();
                for pair in 0..pairs {
                    progress.check()?;
                    let (c0, c1) = (2 * pair, 2 * pair + 1);
                    buf.resize(n * n * n, Complex64::default());
                    self.fill_packed(&mut buf, &weights, &phases, c0, c1);
                    fft.inverse_with_buffer(&mut buf, &mut lines);
                    let samples: Vec<Complex64> = samplers
                        .par_iter()
                        .map(|p| sample(&buf, n, per_class, class, p))
                        .collect();
                    for (&(g, w), v) in per_radius[m].iter().zip(samples) {
                        acc[g][c0] += w * v.re * norm;
                        acc[g][c1] += w * v.im * norm;
                    }
                    tally.step();
                }
            }
        }
        for (p, a) in located.iter().zip(&mut acc) {
            if !third {
                a[GRADIENT_PAIRS.len()..].fill(f64::NAN);
            }
            out[p.slot] = from_components(a);
        }
        drop((weights, buf, lines));
        let sub: Vec<([f64; 3], f64)> = exact.iter().map(|&s| points[s]).collect();
        for (&slot, d) in exact
            .iter()
            .zip(self.smoothed_exact(&sub, window, third, &tally)?)
        {
            out[slot] = d;
        }
        Ok(out)
    }

    /// Fills `buf` with (A_h + i B_h)·window for components `c0` (A) and `c1` (B) shifted by
    /// `phases`, where F_h(k) = (F(k) + F*(−k))/2 is the Hermitian projection of the shifted
    /// field (−k modulo N, so the Nyquist planes map to themselves): its inverse transform is
    /// real and equals the real part of the exact sum at the shifted nodes. Without it the
    /// packing would mix A and B on the Nyquist planes.
    fn fill_packed(
        &self,
        buf: &mut [Complex64],
        window: &[f64],
        phases: &[Vec<Complex64>; 3],
        c0: usize,
        c1: usize,
    ) {
        let n = self.n;
        let kf = 2.0 * std::f64::consts::PI / self.box_size;
        let modes = &self.modes;
        buf.par_chunks_mut(n * n)
            .enumerate()
            .for_each(|(i, plane)| {
                let mi = (n - i) % n;
                for j in 0..n {
                    let mj = (n - j) % n;
                    let phase_ij = phases[0][i] * phases[1][j];
                    let mirror_ij = phases[0][mi] * phases[1][mj];
                    for k in 0..n {
                        let mk = (n - k) % n;
                        let idx = (i * n + j) * n + k;
                        let midx = (mi * n + mj) * n + mk;
                        let kv = [i, j, k].map(|x| frequency(x, n) as f64 * kf);
                        let mkv = [mi, mj, mk].map(|x| frequency(x, n) as f64 * kf);
                        let s = [0, 1, 2].map(|a| modes[a][idx]);
                        let ms = [0, 1, 2].map(|a| modes[a][midx]);
                        let (phase, mirror) = (phase_ij * phases[2][k], mirror_ij * phases[2][mk]);
                        let project = |c| {
                            (component_factor(c, &kv, &s) * phase
                                + (component_factor(c, &mkv, &ms) * mirror).conj())
                                * 0.5
                        };
                        let (a, b) = (project(c0), project(c1));
                        plane[j * n + k] = Complex64::new(a.re - b.im, a.im + b.re) * window[idx];
                    }
                }
            });
    }
}

/// The B-spline interpolation of one node class of the (prefiltered) grid `buf` at a located
/// point: `count` consecutive coarse nodes per axis, periodic.
fn sample(
    buf: &[Complex64],
    n: usize,
    count: usize,
    class: [usize; 3],
    p: &GridPoint,
) -> Complex64 {
    let (base, w) = (
        [0, 1, 2].map(|d| p.base[d][class[d]]),
        [0, 1, 2].map(|d| &p.weights[d][class[d]]),
    );
    let mut total = Complex64::default();
    for a in 0..count {
        let i = (base[0] + a) % n;
        let mut plane = Complex64::default();
        for b in 0..count {
            let j = (base[1] + b) % n;
            let row = &buf[(i * n + j) * n..(i * n + j + 1) * n];
            let mut line = Complex64::default();
            for c in 0..count {
                line += row[(base[2] + c) % n] * w[2][c];
            }
            plane += line * w[1][b];
        }
        total += plane * w[0][a];
    }
    total
}

/// The cardinal B-spline of degree `p`, supported on [0, p + 1] (Cox–de Boor recursion).
fn cardinal_bspline(p: usize, x: f64) -> f64 {
    if p == 0 {
        return if (0.0..1.0).contains(&x) { 1.0 } else { 0.0 };
    }
    let pf = p as f64;
    (x * cardinal_bspline(p - 1, x) + (pf + 1.0 - x) * cardinal_bspline(p - 1, x - 1.0)) / pf
}

/// Weights of the `width` nodes −(width/2 − 1), …, width/2 for the B-spline of degree
/// width − 1 at fraction `f` ∈ [0, 1); entries from `width` on are zero.
fn bspline_weights(width: usize, f: f64) -> [f64; MAX_STENCIL] {
    std::array::from_fn(|o| {
        if o >= width {
            0.0
        } else {
            cardinal_bspline(width - 1, f + (width - 1 - o) as f64)
        }
    })
}

/// The DFT Σ_m β(m) cos(θm) of the degree-(width − 1) B-spline sampled on the integers: the
/// interpolation prefilter is its inverse, per axis (positive for odd degrees).
fn bspline_symbol(width: usize, theta: f64) -> f64 {
    let p = width - 1;
    (0..=p)
        .map(|j| {
            // Node offset m = j − (p − 1)/2 … sampled at the integer m + (p + 1)/2 = j + 1.
            let m = j as f64 - (p as f64 - 1.0) / 2.0;
            cardinal_bspline(p, j as f64 + 1.0) * (theta * m).cos()
        })
        .sum()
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
                        TophatEvaluation::Grid { radius_ratio: 1.05 },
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

    /// The error table of the module documentation (run by hand:
    /// `cargo test --release -p ttt-core tophat::tests::grid_error_table -- --ignored --nocapture`).
    #[test]
    #[ignore = "a measurement, ~1 min"]
    fn grid_error_table() {
        use crate::synth::ic::{displacement_from_density, gaussian_field_k};
        use rand::{Rng, SeedableRng};
        let (n, box_size) = (64, 37.5);
        let spectrum = crate::spectrum::PowerSpectrum::tau_cdm();
        let delta = gaussian_field_k(n, box_size, 7, |k| spectrum.power(k));
        let s = displacement_from_density(&delta, n, box_size);
        let disp: Vec<[f64; 3]> = (0..n * n * n)
            .map(|i| [s[0][i], s[1][i], s[2][i]])
            .collect();
        let field = DisplacementField::new(&disp, n, box_size);
        let spacing = box_size / n as f64;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let count = 400;
        let radius = |rng: &mut rand_chacha::ChaCha8Rng| {
            spacing * (2.9f64.ln() + rng.random::<f64>() * (8.9f64 / 2.9).ln()).exp()
        };
        let random: Vec<([f64; 3], f64)> = (0..count)
            .map(|_| {
                (
                    [0; 3].map(|_| rng.random::<f64>() * box_size),
                    radius(&mut rng),
                )
            })
            .collect();
        let on_nodes: Vec<([f64; 3], f64)> = (0..count)
            .map(|_| {
                let q = [0; 3].map(|_| rng.random_range(0..n) as f64 * spacing);
                (q, radius(&mut rng))
            })
            .collect();
        let exact = |pts: &[([f64; 3], f64)]| {
            field
                .smoothed_many(pts, TophatEvaluation::Exact, &crate::progress::NoProgress)
                .unwrap()
        };
        let (exact_random, exact_nodes) = (exact(&random), exact(&on_nodes));
        let grid = |pts: &[([f64; 3], f64)], ratio, radius_width, width, oversample| {
            let scheme = GridScheme {
                ratio,
                radius_width,
                width,
                oversample,
            };
            let radii: Vec<f64> = pts.iter().map(|&(_, r)| r).collect();
            let SmoothingPlan::Grid {
                smallest_radius, ..
            } = field.plan(
                TophatEvaluation::Grid {
                    radius_ratio: ratio,
                },
                &radii,
            )
            else {
                unreachable!("a grid plan")
            };
            field
                .smoothed_grid(
                    pts,
                    scheme,
                    smallest_radius,
                    Window::TopHat,
                    true,
                    &crate::progress::NoProgress,
                )
                .unwrap()
        };
        println!("radius interpolation only (grid-point q), 8-node Lagrange in ln R:");
        for ratio in [1.03, 1.05, 1.1, 1.2, 1.3] {
            let (g, h) = relative_errors(&grid(&on_nodes, ratio, 8, 6, 1), &exact_nodes);
            println!(
                "  ratio {ratio}: grad {} | third {}",
                summary(g),
                summary(h)
            );
        }
        println!("spatial interpolation only (one radius per run):");
        for (oversample, width) in [(1, 4), (1, 8), (2, 4), (2, 6), (2, 8)] {
            for r in [2.9, 8.9] {
                let pts: Vec<([f64; 3], f64)> =
                    random.iter().map(|(q, _)| (*q, r * spacing)).collect();
                let (g, h) = relative_errors(&grid(&pts, 1.1, 8, width, oversample), &exact(&pts));
                println!(
                    "  oversample {oversample}, width {width}, R = {r}: grad {} | third {}",
                    summary(g),
                    summary(h)
                );
            }
        }
        println!("the default scheme (random q and R):");
        for ratio in [1.03, 1.05, 1.1, 1.2, 1.3] {
            let (g, h) = relative_errors(&grid(&random, ratio, 8, 6, 2), &exact_random);
            println!(
                "  ratio {ratio}: grad {} | third {}",
                summary(g),
                summary(h)
            );
        }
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
