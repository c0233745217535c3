//! Method 1 of the paper (standard TTT): the deformation tensor of the linear displacement
//! field at the proto-halo's centre, top-hat smoothed at the halo's own radius.
//!
//! The displacement S(q) = x_IC − q of every lattice particle is transformed once; the
//! smoothed derivatives at any point q̄ are then exact Fourier sums,
//! ∂_j S_i(q̄) = N⁻³ Re Σ_k W(kR) (i k_j) S_i(k) e^{ik·q̄}, and likewise the second derivatives.
//! Every mode but k = 0 is summed, Nyquist ones included, and the real part taken. The gradient
//! is symmetrised (the deformation tensor of a potential flow is symmetric) and the second
//! derivatives symmetrised over all three indices (those of a potential's third derivatives).
//! This evaluation costs O(N³) per halo: exact, and fine for small grids; large runs need the
//! smoothing radii grouped on one grid.

use rustfft::num_complex::Complex64;

use crate::field::{Fft3, frequency};
use crate::spectrum::tophat_window;

use super::tensors::{Mat3, Tensor3};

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
                    let w = tophat_window(k2.sqrt() * radius);
                    let idx = (i * n + j) * n + k;
                    let phase =
                        Complex64::from_polar(1.0, kv[0] * q[0] + kv[1] * q[1] + kv[2] * q[2]);
                    for a in 0..3 {
                        let s = self.modes[a][idx] * phase * w;
                        for b in 0..3 {
                            // (i k_b) S_a, real part.
                            grad[a][b] += -kv[b] * s.im;
                            for c in 0..3 {
                                // (i k_b)(i k_c) S_a = −k_b k_c S_a.
                                hess[a][b][c] += -kv[b] * kv[c] * s.re;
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
        let h = hess.map(|m| m.map(|r| r.map(|v| v * norm)));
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
