//! The fast evaluation of the smoothed derivatives for many haloes at once: the window
//! separated from the mode by Chebyshev interpolation in R, and each term evaluated off the
//! grid by a non-uniform FFT that is oversampled in x and y and exact in z.
//!
//! **Radius.** For R in [R_lo, R_hi], W(kR) = Σ_m ℓ_m(R) W(k R_m) + ε with R_m the m-th
//! Chebyshev point of the interval and ℓ_m its Lagrange basis polynomial (barycentric form). W
//! oscillates with period 2π/k in R, so the number of terms needed grows with k_max (R_hi −
//! R_lo); [`terms_from`] takes the fewest that bring max |ε| below [`CHEBYSHEV_TOL`] over the grid's
//! whole k range, measured, not estimated. A halo then sums the fields smoothed at the R_m,
//! each weighted by its own ℓ_m(R).
//!
//! **Position.** Each term's field S_a(k) W(k R_m) is wanted at off-grid q̄, with its first and
//! second derivatives. The kz sum is done directly per halo (e^{i kz z} over N/2 + 1 planes).
//! In x and y the plane's coefficients, divided by the Fourier transform φ̂ of a Kaiser–Bessel
//! kernel φ, are placed on a grid σ = 1.25 times finer and inverse-transformed; the field at q̄
//! is then Σ_XY φ(x − X) φ(y − Y) g_XY, and its derivatives use φ′ and φ″ (the Bessel kernel
//! is analytic on its support, so they are bounded). The exact sum's own frequencies are kept:
//! a Nyquist row's mirror term is placed at +N/2, which the finer grid holds apart from −N/2.
//!
//! Everything is summed in a fixed order (planes in fixed chunks), so the result does not
//! depend on the number of threads or on which other haloes are evaluated with it.
//!
//! **Errors** against the reference sum (τCDM on 64³ in a 37.5 Mpc/h box, the lattice spacing
//! of 256³ in 150 Mpc/h; 400 random points, R log-uniform over the band; ‖grid − exact‖ /
//! ‖exact‖ per tensor, median / 99th percentile / maximum; the `grid_error_table` test prints
//! them). The kernel width sets them; the Chebyshev tolerance is far below:
//!
//! | band (spacings) | terms | kernel (σ, w) | gradient | third derivatives |
//! |---|---|---|---|---|
//! | 2.9–8.9 | 32 | 1.25, 10 | 8.5e-7 / 7.9e-6 / 1.3e-5 | 4.4e-5 / 7.3e-4 / 9.0e-4 |
//! | 2.9–8.9 | 32 | 1.25, 12 | 2.3e-8 / 2.0e-7 / 3.6e-7 | 1.1e-6 / 2.1e-5 / 2.8e-5 |
//! | 2.9–8.9 | 32 | **1.25, 14** | 5.0e-10 / 4.6e-9 / 8.7e-9 | 3.2e-8 / 7.0e-7 / 8.3e-7 |
//! | 2.9–8.9 | 32 | 1.5, 10 | 1.8e-7 / 2.2e-6 / 3.1e-6 | 1.1e-5 / 2.1e-4 / 2.9e-4 |
//! | 2.9–8.9 | 32 | 2, 8 | 2.2e-6 / 2.2e-5 / 3.1e-5 | 2.0e-4 / 3.3e-3 / 4.9e-3 |
//! | 2.9–30 | 95 | 1.25, 12 | 3.0e-8 / 3.6e-7 / 5.0e-7 | 2.9e-6 / 6.2e-5 / 7.2e-5 |
//! | 2.9–30 | 95 | **1.25, 14** | 7.2e-10 / 9.6e-9 / 1.3e-8 | 7.5e-8 / 2.0e-6 / 2.3e-6 |
//!
//! The number of terms grows with the band's width in R, not its ratio: 32 for 2.9–8.9
//! spacings, 95 for 2.9–30. Hence the plan's split between the grid and exact sums.
//!
//! On the 256³ demo universe (4219 haloes of 100–3000 particles, 2.9–8.9 spacings, all on the
//! grid with 32 terms) the stage takes 20–36 s on 2 cores (runs differ) against 209–218 s for the
//! exact sums, and
//! against them the spins L = a ε 𝒟 I differ by at most 2.2e-7 (relative, per halo), the
//! third-order terms by 1.2e-5, δ0 and λ1 by 2e-8, and every table entry by 1e-6.

use multiversion::multiversion;
use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};

use crate::field::frequency;
use crate::progress::Cancelled;

use super::exact::HalfModes;
use super::{DisplacementField, RawDerivatives, Tally, Window, shell_windows};

/// Largest interpolation error of W allowed by [`terms`] (W(0) = 1).
pub(super) const CHEBYSHEV_TOL: f64 = 1e-9;

/// Most Chebyshev terms [`terms`] tries.
pub(super) const MAX_TERMS: usize = 160;

/// The oversampling in x and y and the kernel's width.
#[derive(Debug, Clone, Copy)]
pub(super) struct Scheme {
    pub(super) sigma: f64,
    pub(super) width: usize,
}

/// The scheme the plan uses (errors and costs in the module documentation).
pub(super) const SCHEME: Scheme = Scheme {
    sigma: 1.25,
    width: 14,
};

/// The widest kernel supported.
const MAX_WIDTH: usize = 16;

/// Planes summed per parallel task (fixed, so the order of the sums is too).
const PLANES_PER_TASK: usize = 4;

/// The Chebyshev points (first kind) of [lo, hi], m of them.
pub(super) fn chebyshev_radii(lo: f64, hi: f64, m: usize) -> Vec<f64> {
    (0..m)
        .map(|j| {
            let t = ((2 * j + 1) as f64 * std::f64::consts::PI / (2 * m) as f64).cos();
            0.5 * (lo + hi) + 0.5 * (hi - lo) * t
        })
        .collect()
}

/// The Lagrange basis polynomials of the m Chebyshev points of [lo, hi] at `r`, by the
/// barycentric formula (λ_j = (−1)^j sin((2j+1)π/2m)); exactly 1 and 0 at a node.
pub(super) fn lagrange_at(lo: f64, hi: f64, m: usize, r: f64) -> Vec<f64> {
    if m == 1 {
        return vec![1.0];
    }
    let t = (2.0 * r - lo - hi) / (hi - lo);
    let mut l: Vec<f64> = Vec::with_capacity(m);
    for j in 0..m {
        let angle = (2 * j + 1) as f64 * std::f64::consts::PI / (2 * m) as f64;
        let tj = angle.cos();
        if t == tj {
            let mut exact = vec![0.0; m];
            exact[j] = 1.0;
            return exact;
        }
        let sign = if j % 2 == 0 { 1.0 } else { -1.0 };
        l.push(sign * angle.sin() / (t - tj));
    }
    let total: f64 = l.iter().sum();
    l.iter().map(|v| v / total).collect()
}

/// The fewest Chebyshev terms, from `start` on, that interpolate W(kR) over R ∈ [lo, hi]
/// within [`CHEBYSHEV_TOL`] for every k up to `k_max`, or `None` beyond [`MAX_TERMS`]. The
/// error is measured on 257 wavenumbers and 4m + 65 radii. (A band's count bounds that of the
/// bands it holds, so a search over growing bands starts from the last count.)
pub(super) fn terms_from(
    lo: f64,
    hi: f64,
    k_max: f64,
    window: Window,
    start: usize,
) -> Option<usize> {
    if hi <= lo {
        return Some(1);
    }
    let ks: Vec<f64> = (0..=256).map(|i| k_max * i as f64 / 256.0).collect();
    // Below the bandwidth k_max (hi − lo)/2 the interpolation cannot converge.
    let bandwidth = (k_max * (hi - lo) / 2.0).floor() as usize;
    let error = |m: usize| -> f64 {
        let nodes = chebyshev_radii(lo, hi, m);
        // W at the nodes, per wavenumber.
        let at_nodes: Vec<Vec<f64>> = ks
            .iter()
            .map(|&k| nodes.iter().map(|r| window.at(k * r)).collect())
            .collect();
        let samples = 4 * m + 65;
        (0..samples)
            .into_par_iter()
            .map(|s| {
                let r = lo + (hi - lo) * s as f64 / (samples - 1) as f64;
                let l = lagrange_at(lo, hi, m, r);
                ks.iter()
                    .zip(&at_nodes)
                    .map(|(&k, w)| {
                        let approx: f64 = l.iter().zip(w).map(|(a, b)| a * b).sum();
                        (approx - window.at(k * r)).abs()
                    })
                    .fold(0.0, f64::max)
            })
            .reduce(|| 0.0, f64::max)
    };
    (start.max(bandwidth).max(2)..=MAX_TERMS)
        .step_by(2)
        .find(|&m| error(m) <= CHEBYSHEV_TOL)
}

/// I_ν(u)/u^ν as its power series in u² (no cancellation: every term is positive).
fn bessel_over_power(nu: usize, u2: f64) -> f64 {
    let mut term = 1.0 / (2f64.powi(nu as i32) * (1..=nu).map(|k| k as f64).product::<f64>());
    let mut sum = term;
    let q = u2 / 4.0;
    for k in 1..400 {
        term *= q / (k as f64 * (k + nu) as f64);
        sum += term;
        if term <= 1e-17 * sum {
            break;
        }
    }
    sum
}

/// The Kaiser–Bessel kernel φ(t) = I₀(β√(1 − (2t/w)²)) / I₀(β) on |t| ≤ w/2 (t in fine cells).
#[derive(Debug, Clone, Copy)]
pub(super) struct Kernel {
    pub(super) width: usize,
    pub(super) beta: f64,
    i0_beta: f64,
}

impl Kernel {
    /// The width `w` and the shape β = π √((w/σ)² (σ − ½)² − 0.8) for oversampling σ (Beatty,
    /// Nishimura & Pauly 2005).
    pub(super) fn new(width: usize, sigma: f64) -> Self {
        let w = width as f64;
        let beta =
            std::f64::consts::PI * ((w / sigma).powi(2) * (sigma - 0.5).powi(2) - 0.8).sqrt();
        Self {
            width,
            beta,
            i0_beta: bessel_over_power(0, beta * beta),
        }
    }

    /// φ, φ′, φ″ at t.
    pub(super) fn at(&self, t: f64) -> [f64; 3] {
        let w = self.width as f64;
        let s2 = 1.0 - (2.0 * t / w).powi(2);
        if s2 < 0.0 {
            return [0.0; 3];
        }
        let b2 = self.beta * self.beta;
        let u2 = b2 * s2;
        let c = 4.0 * b2 / (w * w);
        let (a0, a1, a2) = (
            bessel_over_power(0, u2),
            bessel_over_power(1, u2),
            bessel_over_power(2, u2),
        );
        [a0, -c * t * a1, -c * a1 + (c * t).powi(2) * a2].map(|v| v / self.i0_beta)
    }

    /// φ̂(ξ) = ∫ φ(t) e^{−iξt} dt = w sinh(√(β² − α²)) / (√(β² − α²) I₀(β)), α = ξw/2.
    pub(super) fn transform(&self, xi: f64) -> f64 {
        let w = self.width as f64;
        let alpha = xi * w / 2.0;
        let d = self.beta * self.beta - alpha * alpha;
        let shape = if d > 0.0 {
            let r = d.sqrt();
            r.sinh() / r
        } else if d < 0.0 {
            let r = (-d).sqrt();
            r.sin() / r
        } else {
            1.0
        };
        w * shape / self.i0_beta
    }
}

/// The smallest 2^a 3^b 5^c at least `min`.
fn smooth_size(min: usize) -> usize {
    (min.max(1)..)
        .find(|&m| {
            let mut v = m;
            for p in [2, 3, 5] {
                while v.is_multiple_of(p) {
                    v /= p;
                }
            }
            v == 1
        })
        .expect("some 5-smooth number is larger")
}

/// The side of the oversampled grid for a lattice of side n: at least σn and n + 2, so that
/// the frequencies ±N/2 land on different nodes.
pub(super) fn fine_side(n: usize, sigma: f64) -> usize {
    smooth_size(((sigma * n as f64).ceil() as usize).max(n + 2))
}

/// One halo's place on the fine grid.
struct Located {
    /// First node per axis (x, y) and the weights φ^(d)/h′^d of the `width` nodes from it.
    first: [usize; 2],
    width: usize,
    weights: [[[f64; MAX_WIDTH]; 3]; 2],
    /// e^{i fz kf z} per plane.
    ez: Vec<Complex64>,
    /// ℓ_m(R) per term.
    coeffs: Vec<f64>,
}

/// A mode of one plane placed on the fine grid: the node (row fx, column fy), |k|² in units
/// of kf², and the three coefficients S_a · weight / (φ̂x φ̂y N³).
struct Placed {
    node: usize,
    n2: usize,
    c: [Complex64; 3],
}

/// The raw derivatives at `points` (all with finite q and R within [lo, hi]) from `terms`
/// Chebyshev radii.
#[allow(clippy::too_many_arguments)]
pub(super) fn smoothed(
    field: &DisplacementField,
    half: &HalfModes,
    points: &[([f64; 3], f64)],
    (lo, hi, terms): (f64, f64, usize),
    scheme: Scheme,
    window: Window,
    third: bool,
    tally: &Tally<'_>,
) -> Result<Vec<RawDerivatives>, Cancelled> {
    let Scheme { sigma, width } = scheme;
    assert!(
        width <= MAX_WIDTH && width.is_multiple_of(2),
        "kernel width {width}"
    );
    if points.is_empty() {
        return Ok(Vec::new());
    }
    let n = field.n;
    let nz = half.nz;
    let kf = 2.0 * std::f64::consts::PI / field.box_size;
    let hn = (n / 2) as i64;
    let even = n.is_multiple_of(2);
    let m_side = fine_side(n, sigma);
    let fine_spacing = field.box_size / m_side as f64;
    let kernel = Kernel::new(width, sigma);
    let radii = chebyshev_radii(lo, hi, terms);
    let windows: Vec<Vec<f64>> = radii
        .par_iter()
        .map(|&r| shell_windows(window, kf, n, r))
        .collect();
    // 1/φ̂ per frequency −N/2 … N/2 (φ̂ is even).
    let deconvolve: Vec<f64> = (-hn..=hn)
        .map(|f| 1.0 / kernel.transform(2.0 * std::f64::consts::PI * f as f64 / m_side as f64))
        .collect();
    let kz: Vec<f64> = (0..nz).map(|z| frequency(z, n) as f64 * kf).collect();
    let located: Vec<Located> = points
        .iter()
        .map(|&(q, r)| {
            let mut first = [0; 2];
            let mut weights = [[[0.0; MAX_WIDTH]; 3]; 2];
            for d in 0..2 {
                let u = (q[d] / fine_spacing).rem_euclid(m_side as f64);
                let fl = u.floor();
                let node0 = fl as i64 - (width / 2) as i64 + 1;
                first[d] = node0.rem_euclid(m_side as i64) as usize;
                for s in 0..width {
                    let v = kernel.at(u - (node0 + s as i64) as f64);
                    for (order, value) in v.iter().enumerate() {
                        weights[d][order][s] = value / fine_spacing.powi(order as i32);
                    }
                }
            }
            Located {
                first,
                width,
                weights,
                ez: kz
                    .iter()
                    .map(|k| Complex64::from_polar(1.0, k * q[2]))
                    .collect(),
                coeffs: lagrange_at(lo, hi, terms, r.abs()),
            }
        })
        .collect();

    let mut planner = FftPlanner::new();
    let fft: std::sync::Arc<dyn Fft<f64>> = planner.plan_fft_inverse(m_side);
    let norm = 1.0 / (n * n * n) as f64;
    let tasks: Vec<std::ops::Range<usize>> = (0..nz)
        .step_by(PLANES_PER_TASK)
        .map(|p| p..(p + PLANES_PER_TASK).min(nz))
        .collect();
    let partials: Vec<Vec<RawDerivatives>> = tasks
        .par_iter()
        .with_max_len(1)
        .map(|planes| {
            let mut acc = vec![RawDerivatives::default(); located.len()];
            let mut bufs = [0; 3].map(|_| vec![Complex64::default(); m_side * m_side]);
            let mut transposed = vec![Complex64::default(); m_side * m_side];
            let mut scratch = vec![Complex64::default(); fft.get_inplace_scratch_len()];
            for p in planes.clone() {
                let fz = frequency(p, n);
                let single = p == 0 || (even && p == n / 2);
                let placed = place_plane(half, n, p, fz, single, &deconvolve, m_side, norm);
                for (m, wm) in windows.iter().enumerate() {
                    tally.progress.check()?;
                    for (a, buf) in bufs.iter_mut().enumerate() {
                        spread(buf, &placed, a, wm);
                        // Rows fx ∈ [−N/2, N/2] hold the modes: transform those along fy.
                        let low = (hn as usize + 1) * m_side;
                        let high = (m_side - hn as usize) * m_side;
                        fft.process_with_scratch(&mut buf[..low], &mut scratch);
                        fft.process_with_scratch(&mut buf[high..], &mut scratch);
                        transpose(buf, &mut transposed, m_side);
                        fft.process_with_scratch(&mut transposed, &mut scratch);
                        std::mem::swap(buf, &mut transposed);
                    }
                    for (loc, raw) in located.iter().zip(acc.iter_mut()) {
                        let ez = loc.ez[p];
                        let kzp = kz[p];
                        let l = loc.coeffs[m];
                        for (a, buf) in bufs.iter().enumerate() {
                            let c = contract(buf, m_side, loc);
                            raw.add_plane(a, &c, ez * l, kzp, third);
                        }
                    }
                }
                tally.step();
            }
            Ok(acc)
        })
        .collect::<Result<_, Cancelled>>()?;
    let mut total = vec![RawDerivatives::default(); located.len()];
    for part in &partials {
        for (t, p) in total.iter_mut().zip(part) {
            t.accumulate(p);
        }
    }
    Ok(total)
}

/// The modes of plane `p` (frequency `fz`) with their fine-grid nodes. Off the planes summed
/// singly, a mode stands for itself and its mirror: weight 2, or on a Nyquist row a second
/// entry at the mirror's frequencies (+N/2 for −N/2).
#[allow(clippy::too_many_arguments)]
fn place_plane(
    half: &HalfModes,
    n: usize,
    p: usize,
    fz: i64,
    single: bool,
    deconvolve: &[f64],
    m_side: usize,
    norm: f64,
) -> Vec<Placed> {
    let hn = (n / 2) as i64;
    let even = n.is_multiple_of(2);
    let node = |f: i64| f.rem_euclid(m_side as i64) as usize;
    let mut out = Vec::with_capacity(n * n + 2 * n);
    for i in 0..n {
        let fi = frequency(i, n);
        for j in 0..n {
            let fj = frequency(j, n);
            let n2 = (fi * fi + fj * fj + fz * fz) as usize;
            if n2 == 0 {
                continue;
            }
            let idx = (i * n + j) * half.nz + p;
            let s = [0, 1, 2].map(|a| Complex64::new(half.re[a][idx], half.im[a][idx]));
            let mut put = |fx: i64, fy: i64, weight: f64| {
                let scale =
                    weight * norm * deconvolve[(fx + hn) as usize] * deconvolve[(fy + hn) as usize];
                out.push(Placed {
                    node: node(fx) * m_side + node(fy),
                    n2,
                    c: s.map(|v| v * scale),
                });
            };
            if single {
                put(fi, fj, 1.0);
            } else if even && (fi == -hn || fj == -hn) {
                let flip = |f: i64| if f == -hn { hn } else { f };
                put(fi, fj, 1.0);
                put(flip(fi), flip(fj), 1.0);
            } else {
                put(fi, fj, 2.0);
            }
        }
    }
    out
}

/// `buf` = component `a` of the plane's modes `placed`, each times the term's window `wm` at its
/// |k|². Compiled for wider vectors too: the same operations in the same order, so the same
/// bits (as the unbinding's sums, see [`crate::halo::tree`]).
#[multiversion(targets("x86_64+avx512f+avx2+avx", "x86_64+avx2+avx"))]
fn spread(buf: &mut [Complex64], placed: &[Placed], a: usize, wm: &[f64]) {
    buf.fill(Complex64::default());
    for e in placed {
        buf[e.node] += e.c[a] * wm[e.n2];
    }
}

/// `dst` = `src` transposed, both m × m.
fn transpose(src: &[Complex64], dst: &mut [Complex64], m: usize) {
    const TILE: usize = 16;
    for bi in (0..m).step_by(TILE) {
        for bj in (0..m).step_by(TILE) {
            for i in bi..(bi + TILE).min(m) {
                for j in bj..(bj + TILE).min(m) {
                    dst[j * m + i] = src[i * m + j];
                }
            }
        }
    }
}

/// Σ_XY φ^(dx)(x − X) φ^(dy)(y − Y) g[Y][X] for (dx, dy) = (0,0), (1,0), (0,1), (2,0),
/// (1,1), (0,2). Compiled for wider vectors too, with the same bits (see [`spread`]).
#[multiversion(targets("x86_64+avx512f+avx2+avx", "x86_64+avx2+avx"))]
fn contract(g: &[Complex64], m: usize, loc: &Located) -> [Complex64; 6] {
    let [wx, wy] = &loc.weights;
    let mut c = [Complex64::default(); 6];
    let x0 = loc.first[0];
    let width = loc.width;
    let wrap_x = x0 + width > m;
    for t in 0..width {
        let y = (loc.first[1] + t) % m;
        let row = &g[y * m..(y + 1) * m];
        let mut r = [Complex64::default(); 3];
        if wrap_x {
            for s in 0..width {
                let v = row[(x0 + s) % m];
                for d in 0..3 {
                    r[d] += v * wx[d][s];
                }
            }
        } else {
            let seg = &row[x0..x0 + width];
            for (s, v) in seg.iter().enumerate() {
                for d in 0..3 {
                    r[d] += v * wx[d][s];
                }
            }
        }
        let (w0, w1, w2) = (wy[0][t], wy[1][t], wy[2][t]);
        c[0] += r[0] * w0;
        c[1] += r[1] * w0;
        c[2] += r[0] * w1;
        c[3] += r[2] * w0;
        c[4] += r[1] * w1;
        c[5] += r[0] * w2;
    }
    c
}
