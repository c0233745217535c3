//! Periodic cubic grids: 3-D FFTs, wavenumbers and cloud-in-cell mass assignment.
//!
//! Conventions: a grid of side `n` stores cell `(i, j, k)` at index `(i·n + j)·n + k` (i slowest).
//! The forward transform is f̂(k) = Σ_x f(x) e^{−ik·x} and the inverse Σ_k f̂(k) e^{+ik·x}, both
//! unnormalised (as rustfft), so inverse(forward(f)) = n³ f. The integer frequency of index `i`
//! is `i` for `i < n/2` and `i − n` above; for even `n` the Nyquist index `n/2` is its own mirror,
//! so derivatives zero it (see [`Fft3::derivative_factor`]).
//!
//! Every routine here is deterministic: parallel work is split by grid planes or lines, never
//! by reductions whose order depends on scheduling, so the same input gives the same bits on
//! any number of threads.

use std::sync::Arc;

use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};

/// Forward and inverse complex FFTs on an `n³` periodic grid.
#[derive(Clone)]
pub struct Fft3 {
    n: usize,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
}

impl std::fmt::Debug for Fft3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fft3").field("n", &self.n).finish()
    }
}

impl Fft3 {
    /// Plans the transforms for side `n`.
    ///
    /// # Panics
    /// If `n` is zero.
    pub fn new(n: usize) -> Self {
        assert!(n > 0, "grid side must be positive");
        let mut planner = FftPlanner::new();
        Self {
            n,
            forward: planner.plan_fft_forward(n),
            inverse: planner.plan_fft_inverse(n),
        }
    }

    /// The grid side.
    pub fn n(&self) -> usize {
        self.n
    }

    /// In-place forward transform of an `n³` grid.
    ///
    /// # Panics
    /// If `data.len() != n³`.
    pub fn forward(&self, data: &mut [Complex64]) {
        self.transform(data, &self.forward, &mut Vec::new());
    }

    /// [`Fft3::forward`] reusing `buffer` (resized to n³) for the strided axis, so repeated
    /// transforms do not allocate.
    ///
    /// # Panics
    /// If `data.len() != n³`.
    pub fn forward_with_buffer(&self, data: &mut [Complex64], buffer: &mut Vec<Complex64>) {
        self.transform(data, &self.forward, buffer);
    }

    /// [`Fft3::inverse`] reusing `buffer` (resized to n³).
    ///
    /// # Panics
    /// If `data.len() != n³`.
    pub fn inverse_with_buffer(&self, data: &mut [Complex64], buffer: &mut Vec<Complex64>) {
        self.transform(data, &self.inverse, buffer);
    }

    /// In-place inverse transform (unnormalised: divide by n³ to invert [`Fft3::forward`]).
    ///
    /// # Panics
    /// If `data.len() != n³`.
    pub fn inverse(&self, data: &mut [Complex64]) {
        self.transform(data, &self.inverse, &mut Vec::new());
    }

    fn transform(
        &self,
        data: &mut [Complex64],
        fft: &Arc<dyn Fft<f64>>,
        lines: &mut Vec<Complex64>,
    ) {
        let n = self.n;
        assert_eq!(data.len(), n * n * n, "grid must hold n³ cells");
        let scratch_len = fft.get_inplace_scratch_len();
        // Axis 2 is contiguous.
        data.par_chunks_mut(n * n).for_each(|plane| {
            let mut scratch = vec![Complex64::default(); scratch_len];
            fft.process_with_scratch(plane, &mut scratch);
        });
        // Axis 1: transpose each i-plane so that j is contiguous, transform, transpose back.
        data.par_chunks_mut(n * n).for_each(|plane| {
            let mut scratch = vec![Complex64::default(); scratch_len];
            let mut lines = vec![Complex64::default(); n * n];
            for j in 0..n {
                for k in 0..n {
                    lines[k * n + j] = plane[j * n + k];
                }
            }
            fft.process_with_scratch(&mut lines, &mut scratch);
            for j in 0..n {
                for k in 0..n {
                    plane[j * n + k] = lines[k * n + j];
                }
            }
        });
        // Axis 0: gather lines along i into a buffer ordered (j, k, i), transform, scatter.
        lines.resize(n * n * n, Complex64::default());
        let src: &[Complex64] = data;
        lines
            .par_chunks_mut(n * n)
            .enumerate()
            .for_each(|(j, block)| {
                let mut scratch = vec![Complex64::default(); scratch_len];
                for k in 0..n {
                    let line = &mut block[k * n..(k + 1) * n];
                    for (i, c) in line.iter_mut().enumerate() {
                        *c = src[(i * n + j) * n + k];
                    }
                }
                fft.process_with_scratch(block, &mut scratch);
            });
        data.par_chunks_mut(n * n)
            .enumerate()
            .for_each(|(i, plane)| {
                for j in 0..n {
                    for k in 0..n {
                        plane[j * n + k] = lines[(j * n + k) * n + i];
                    }
                }
            });
    }

    /// Signed integer frequency of index `i` on this grid.
    pub fn frequency(&self, i: usize) -> i64 {
        frequency(i, self.n)
    }

    /// The factor `i·k` of a first derivative along one axis for index `i` (k in units of the
    /// fundamental 2π/L), zero at the Nyquist index so that derivatives of real fields stay real
    /// and PM forces conserve momentum exactly.
    pub fn derivative_factor(&self, i: usize) -> f64 {
        if self.n.is_multiple_of(2) && i == self.n / 2 {
            0.0
        } else {
            self.frequency(i) as f64
        }
    }
}

/// Signed integer frequency of index `i` on a grid of side `n`: `i` below `n/2`, `i − n` from
/// `n/2` up (so the Nyquist index of an even grid maps to −n/2).
pub fn frequency(i: usize, n: usize) -> i64 {
    if i < n.div_ceil(2) {
        i as i64
    } else {
        i as i64 - n as i64
    }
}

/// Lifts a real grid to complex.
pub fn to_complex(real: &[f64]) -> Vec<Complex64> {
    real.par_iter().map(|&r| Complex64::new(r, 0.0)).collect()
}

/// Cloud-in-cell mass assignment of unit-weight particles onto an `n³` periodic grid of a box
/// of side `box_size`, returning the density contrast δ = ρ/ρ̄ − 1 per cell. Cell (i, j, k)
/// is the node at (i, j, k)·box/n: a particle exactly on a node gives all its mass to it.
pub fn cic_density_contrast(pos: &[[f64; 3]], box_size: f64, n: usize) -> Vec<f64> {
    let mut rho = cic_assign(pos, box_size, n);
    let mean = pos.len() as f64 / (n * n * n) as f64;
    rho.par_iter_mut().for_each(|r| *r = *r / mean - 1.0);
    rho
}

/// The CIC stencil of one position: base node indices and weights of the lower node per axis.
#[inline]
fn cic_stencil(x: &[f64; 3], box_size: f64, n: usize) -> ([usize; 3], [f64; 3]) {
    let mut base = [0usize; 3];
    let mut frac = [0.0; 3];
    let scale = n as f64 / box_size;
    for d in 0..3 {
        let u = (x[d] * scale).rem_euclid(n as f64);
        let fl = u.floor();
        // rem_euclid can round up to exactly n for tiny negative inputs.
        base[d] = (fl as usize) % n;
        frac[d] = u - fl;
    }
    (base, frac)
}

/// Cloud-in-cell assignment: the number of particles per cell (each particle's unit weight
/// shared among the 8 surrounding nodes). Deterministic: particles are bucketed by their lower
/// x-plane and each output plane sums its contributions in particle order.
pub fn cic_assign(pos: &[[f64; 3]], box_size: f64, n: usize) -> Vec<f64> {
    let mut grid = Vec::new();
    cic_assign_into(pos, box_size, n, &mut grid);
    grid
}

/// [`cic_assign`] into an existing grid (resized to n³ and overwritten).
pub fn cic_assign_into(pos: &[[f64; 3]], box_size: f64, n: usize, grid: &mut Vec<f64>) {
    let stencils: Vec<([usize; 3], [f64; 3])> = pos
        .par_iter()
        .map(|x| cic_stencil(x, box_size, n))
        .collect();
    // Counting sort of particle indices by base x-plane.
    let mut start = vec![0usize; n + 1];
    for (b, _) in &stencils {
        start[b[0] + 1] += 1;
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; stencils.len()];
    for (p, (b, _)) in stencils.iter().enumerate() {
        order[fill[b[0]]] = p as u32;
        fill[b[0]] += 1;
    }
    grid.clear();
    grid.resize(n * n * n, 0.0);
    grid.par_chunks_mut(n * n)
        .enumerate()
        .for_each(|(plane_idx, plane)| {
            // Particles whose lower plane is this one (weight 1 − fx) or the previous (weight fx);
            // for n = 1 both passes land on the one plane, with weights summing to 1.
            let prev = (plane_idx + n - 1) % n;
            for (src_plane, upper) in [(plane_idx, false), (prev, true)] {
                for &p in &order[start[src_plane]..start[src_plane + 1]] {
                    let (b, f) = stencils[p as usize];
                    let wx = if upper { f[0] } else { 1.0 - f[0] };
                    deposit_plane(plane, n, b, f, wx);
                }
            }
        });
}

#[inline]
fn deposit_plane(plane: &mut [f64], n: usize, b: [usize; 3], f: [f64; 3], wx: f64) {
    let j1 = (b[1] + 1) % n;
    let k1 = (b[2] + 1) % n;
    let (wy0, wy1) = (1.0 - f[1], f[1]);
    let (wz0, wz1) = (1.0 - f[2], f[2]);
    plane[b[1] * n + b[2]] += wx * wy0 * wz0;
    plane[b[1] * n + k1] += wx * wy0 * wz1;
    plane[j1 * n + b[2]] += wx * wy1 * wz0;
    plane[j1 * n + k1] += wx * wy1 * wz1;
}

/// Cloud-in-cell interpolation of a grid field to positions (the transpose of [`cic_assign`],
/// which is what makes PM forces conserve momentum).
pub fn cic_interpolate(grid: &[f64], n: usize, box_size: f64, pos: &[[f64; 3]]) -> Vec<f64> {
    pos.par_iter()
        .map(|x| cic_interpolate_one(grid, n, box_size, x))
        .collect()
}

/// Calls `visit(cell, weight)` for the 8 CIC nodes of position `x`.
#[inline]
fn for_each_cic_node(x: &[f64; 3], box_size: f64, n: usize, mut visit: impl FnMut(usize, f64)) {
    let (b, f) = cic_stencil(x, box_size, n);
    for (di, wx) in [(0, 1.0 - f[0]), (1, f[0])] {
        let i = (b[0] + di) % n;
        for (dj, wy) in [(0, 1.0 - f[1]), (1, f[1])] {
            let j = (b[1] + dj) % n;
            for (dk, wz) in [(0, 1.0 - f[2]), (1, f[2])] {
                visit((i * n + j) * n + (b[2] + dk) % n, wx * wy * wz);
            }
        }
    }
}

/// [`cic_interpolate`] at one position.
pub fn cic_interpolate_one(grid: &[f64], n: usize, box_size: f64, x: &[f64; 3]) -> f64 {
    let mut sum = 0.0;
    for_each_cic_node(x, box_size, n, |cell, w| sum += w * grid[cell]);
    sum
}

/// [`cic_interpolate_one`] of a vector field stored as one `[f64; 3]` per cell.
pub fn cic_interpolate_vec3(grid: &[[f64; 3]], n: usize, box_size: f64, x: &[f64; 3]) -> [f64; 3] {
    let mut sum = [0.0; 3];
    for_each_cic_node(x, box_size, n, |cell, w| {
        for (s, g) in sum.iter_mut().zip(&grid[cell]) {
            *s += w * g;
        }
    });
    sum
}

/// The CIC window in Fourier space along one axis, sinc²(πm/n) for integer frequency m; the
/// assignment multiplies each mode by the product over the three axes.
pub fn cic_window(m: i64, n: usize) -> f64 {
    if m == 0 {
        return 1.0;
    }
    let x = std::f64::consts::PI * m as f64 / n as f64;
    let s = x.sin() / x;
    s * s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive_dft(data: &[Complex64], n: usize, sign: f64) -> Vec<Complex64> {
        let mut out = vec![Complex64::default(); n * n * n];
        for (a, o) in out.iter_mut().enumerate() {
            let (ka, kb, kc) = (a / (n * n), (a / n) % n, a % n);
            for (b, v) in data.iter().enumerate() {
                let (x, y, z) = (b / (n * n), (b / n) % n, b % n);
                let phase = sign * 2.0 * std::f64::consts::PI * ((ka * x + kb * y + kc * z) as f64)
                    / n as f64;
                *o += v * Complex64::from_polar(1.0, phase);
            }
        }
        out
    }

    fn pseudo_random(len: usize, seed: u64) -> Vec<Complex64> {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        (0..len).map(|_| Complex64::new(next(), next())).collect()
    }

    #[test]
    fn fft_matches_naive_dft_for_odd_and_even_sides() {
        for n in [1, 2, 5, 6] {
            let data = pseudo_random(n * n * n, n as u64);
            let fft = Fft3::new(n);
            let mut fwd = data.clone();
            fft.forward(&mut fwd);
            let expect = naive_dft(&data, n, -1.0);
            for (a, b) in fwd.iter().zip(&expect) {
                assert!((a - b).norm() < 1e-10, "n={n}: {a} vs {b}");
            }
            let mut inv = data.clone();
            fft.inverse(&mut inv);
            let expect = naive_dft(&data, n, 1.0);
            for (a, b) in inv.iter().zip(&expect) {
                assert!((a - b).norm() < 1e-10, "n={n}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn fft_round_trip_scales_by_cell_count() {
        let n = 16;
        let data = pseudo_random(n * n * n, 7);
        let fft = Fft3::new(n);
        let mut work = data.clone();
        fft.forward(&mut work);
        fft.inverse(&mut work);
        let scale = (n * n * n) as f64;
        for (a, b) in work.iter().zip(&data) {
            assert!((a / scale - b).norm() < 1e-12);
        }
    }

    #[test]
    fn frequencies_are_signed_with_nyquist_negative() {
        let f: Vec<i64> = (0..6).map(|i| frequency(i, 6)).collect();
        assert_eq!(f, vec![0, 1, 2, -3, -2, -1]);
        let f: Vec<i64> = (0..5).map(|i| frequency(i, 5)).collect();
        assert_eq!(f, vec![0, 1, 2, -2, -1]);
        let fft = Fft3::new(6);
        assert_eq!(fft.derivative_factor(3), 0.0);
        assert_eq!(fft.derivative_factor(4), -2.0);
    }

    #[test]
    fn cic_conserves_mass_and_is_transpose_of_interpolation() {
        let n = 8;
        let box_size = 3.0;
        let raw = pseudo_random(200, 3);
        let pos: Vec<[f64; 3]> = raw
            .chunks(2)
            .map(|c| {
                [
                    (c[0].re + 0.5) * box_size,
                    (c[0].im + 0.5) * box_size * 2.0 - 1.0, // some outside the box
                    (c[1].re + 0.5) * box_size,
                ]
            })
            .collect();
        let grid = cic_assign(&pos, box_size, n);
        let total: f64 = grid.iter().sum();
        assert!((total - pos.len() as f64).abs() < 1e-10);
        // ⟨assign(x), g⟩ = Σ_p interp(g)(x_p) for any field g.
        let g: Vec<f64> = pseudo_random(n * n * n, 9).iter().map(|c| c.re).collect();
        let lhs: f64 = grid.iter().zip(&g).map(|(a, b)| a * b).sum();
        let rhs: f64 = cic_interpolate(&g, n, box_size, &pos).iter().sum();
        assert!((lhs - rhs).abs() < 1e-10, "{lhs} vs {rhs}");
    }

    #[test]
    fn cic_of_particle_on_node_is_a_delta() {
        let n = 4;
        let grid = cic_assign(&[[0.5, 0.25, 0.75]], 1.0, n);
        let idx = (2 * n + 1) * n + 3;
        for (i, v) in grid.iter().enumerate() {
            assert_eq!(*v, if i == idx { 1.0 } else { 0.0 });
        }
    }
}

/// One bin of a measured power spectrum.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PowerBin {
    /// Mean |k| of the modes in the bin, h/Mpc.
    pub k: f64,
    /// Mean P(k), (Mpc/h)³.
    pub power: f64,
    /// Number of independent modes (each ±k pair counted once).
    pub modes: usize,
}

/// The power spectrum of the real field `delta` (an `n³` grid of a box of side `box_size`),
/// in bins of width of the fundamental mode up to the Nyquist frequency. `window` divides each
/// mode's power (e.g. the CIC window squared); modes with a Nyquist component are skipped.
pub fn power_spectrum(
    delta: &[f64],
    n: usize,
    box_size: f64,
    window: impl Fn([i64; 3]) -> f64 + Sync,
) -> Vec<PowerBin> {
    let mut dk = to_complex(delta);
    Fft3::new(n).forward(&mut dk);
    let kf = 2.0 * std::f64::consts::PI / box_size;
    let nyq = (n / 2) as i64;
    let n_bins = nyq as usize;
    let norm = box_size.powi(3) / ((n * n * n) as f64).powi(2);
    // Sum per x-plane, then combine planes in order, so the result does not depend on threads.
    let per_plane: Vec<Vec<(f64, f64, usize)>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut bins = vec![(0.0, 0.0, 0usize); n_bins];
            let fi = frequency(i, n);
            for j in 0..n {
                let fj = frequency(j, n);
                for k in 0..n {
                    let fk = frequency(k, n);
                    if n.is_multiple_of(2) && (fi == -nyq || fj == -nyq || fk == -nyq) {
                        continue;
                    }
                    // Count each ±k pair once: keep the half-space with the first nonzero
                    // component positive.
                    let first = if fi != 0 {
                        fi
                    } else if fj != 0 {
                        fj
                    } else {
                        fk
                    };
                    if first <= 0 {
                        continue;
                    }
                    let m = ((fi * fi + fj * fj + fk * fk) as f64).sqrt();
                    let b = m.round() as usize;
                    if b == 0 || b > n_bins {
                        continue;
                    }
                    let p = dk[(i * n + j) * n + k].norm_sqr() * norm / window([fi, fj, fk]);
                    let e = &mut bins[b - 1];
                    e.0 += m * kf;
                    e.1 += p;
                    e.2 += 1;
                }
            }
            bins
        })
        .collect();
    let mut total = vec![(0.0, 0.0, 0usize); n_bins];
    for plane in per_plane {
        for (t, p) in total.iter_mut().zip(plane) {
            t.0 += p.0;
            t.1 += p.1;
            t.2 += p.2;
        }
    }
    total
        .into_iter()
        .filter(|t| t.2 > 0)
        .map(|(k, p, m)| PowerBin {
            k: k / m as f64,
            power: p / m as f64,
            modes: m,
        })
        .collect()
}

/// The power spectrum of particle positions by CIC assignment on an `n³` grid, deconvolved
/// for the CIC window. No shot-noise term is subtracted (a displaced lattice has none).
pub fn particle_power_spectrum(pos: &[[f64; 3]], box_size: f64, n: usize) -> Vec<PowerBin> {
    let delta = cic_density_contrast(pos, box_size, n);
    power_spectrum(&delta, n, box_size, |f| {
        let w: f64 = f.iter().map(|&m| cic_window(m, n)).product();
        w * w
    })
}
