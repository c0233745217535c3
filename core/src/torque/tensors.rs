//! Second- and third-order moments of a particle set, the symmetric least-squares deformation
//! tensor of a velocity field (the paper's eq. 13), and the tidal-torque spin they predict.

// Explicit indices mirror the tensor formulas (ε_ijk 𝒟_kl I_lj), which iterators would obscure.
#![allow(clippy::needless_range_loop)]

/// A 3×3 matrix, row major.
pub type Mat3 = [[f64; 3]; 3];

/// A rank-3 tensor T[i][j][k].
pub type Tensor3 = [[[f64; 3]; 3]; 3];

/// The Levi-Civita symbol ε_ijk.
#[inline]
pub fn levi_civita(i: usize, j: usize, k: usize) -> f64 {
    match (i, j, k) {
        (0, 1, 2) | (1, 2, 0) | (2, 0, 1) => 1.0,
        (0, 2, 1) | (2, 1, 0) | (1, 0, 2) => -1.0,
        _ => 0.0,
    }
}

/// The inertia tensor I_ij = Σ m q′_i q′_j of positions `rel` relative to their centre.
pub fn inertia(rel: &[[f64; 3]], mass: &[f64]) -> Mat3 {
    let mut t = [[0.0; 3]; 3];
    for (q, &m) in rel.iter().zip(mass) {
        for i in 0..3 {
            for j in 0..3 {
                t[i][j] += m * q[i] * q[j];
            }
        }
    }
    t
}

/// The third moment I⁽³⁾_ijk = Σ m q′_i q′_j q′_k.
pub fn third_moment(rel: &[[f64; 3]], mass: &[f64]) -> Tensor3 {
    let mut t = [[[0.0; 3]; 3]; 3];
    for (q, &m) in rel.iter().zip(mass) {
        for i in 0..3 {
            for j in 0..3 {
                let mij = m * q[i] * q[j];
                for k in 0..3 {
                    t[i][j][k] += mij * q[k];
                }
            }
        }
    }
    t
}

/// The second-order tidal-torque spin L_i = a ε_ijk 𝒟_kl I_lj: the angular momentum a Σ m q′ × v′
/// of particles moving with v′ = 𝒟 q′ (see the module docs of [`crate::torque`]).
pub fn spin_second_order(scale_factor: f64, deformation: &Mat3, inertia: &Mat3) -> [f64; 3] {
    let mut l = [0.0; 3];
    for (i, li) in l.iter_mut().enumerate() {
        for j in 0..3 {
            for k in 0..3 {
                let e = levi_civita(i, j, k);
                if e == 0.0 {
                    continue;
                }
                for (d, row) in deformation[k].iter().zip(inertia) {
                    *li += e * d * row[j];
                }
            }
        }
    }
    l.map(|c| scale_factor * c)
}

/// The third-order term L_i = ½ a ε_ijk 𝒟⁽³⁾_klm I⁽³⁾_lmj: the angular momentum of particles
/// moving with v′_k = ½ 𝒟⁽³⁾_klm q′_l q′_m.
pub fn spin_third_order(
    scale_factor: f64,
    third_derivative: &Tensor3,
    moment: &Tensor3,
) -> [f64; 3] {
    let mut l = [0.0; 3];
    for (i, li) in l.iter_mut().enumerate() {
        for j in 0..3 {
            for k in 0..3 {
                let e = levi_civita(i, j, k);
                if e == 0.0 {
                    continue;
                }
                for lidx in 0..3 {
                    for m in 0..3 {
                        *li += e * third_derivative[k][lidx][m] * moment[lidx][m][j];
                    }
                }
            }
        }
    }
    l.map(|c| 0.5 * scale_factor * c)
}

/// The symmetric 𝒟 that minimises Σ m |v′ − 𝒟 q′|² (the paper's eq. 13), or `None` when the
/// positions do not span three dimensions (fewer than 3 independent directions). `rel` and
/// `vel` are relative to the mass-weighted centre and mean velocity.
pub fn fit_symmetric_deformation(rel: &[[f64; 3]], vel: &[[f64; 3]], mass: &[f64]) -> Option<Mat3> {
    // Unknowns: the six independent components (xx, yy, zz, xy, xz, yz).
    const PAIRS: [(usize, usize); 6] = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];
    // ∂(𝒟 q)_r / ∂u_p for unknown p: for (a, b), it is q_b at row a plus q_a at row b (a ≠ b).
    let basis = |q: &[f64; 3], p: usize| -> [f64; 3] {
        let (a, b) = PAIRS[p];
        let mut e = [0.0; 3];
        e[a] += q[b];
        if a != b {
            e[b] += q[a];
        }
        e
    };
    let mut normal = [[0.0; 6]; 6];
    let mut rhs = [0.0; 6];
    for ((q, v), &m) in rel.iter().zip(vel).zip(mass) {
        let cols: [[f64; 3]; 6] = std::array::from_fn(|p| basis(q, p));
        for p in 0..6 {
            rhs[p] += m * dot(&cols[p], v);
            for s in 0..6 {
                normal[p][s] += m * dot(&cols[p], &cols[s]);
            }
        }
    }
    let u = solve6(normal, rhs)?;
    let mut d = [[0.0; 3]; 3];
    for (p, &(a, b)) in PAIRS.iter().enumerate() {
        d[a][b] = u[p];
        d[b][a] = u[p];
    }
    Some(d)
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Gaussian elimination with partial pivoting; `None` for a (numerically) singular system.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    let scale = a.iter().flatten().fold(0.0f64, |s, x| s.max(x.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return None;
    }
    for col in 0..6 {
        let pivot = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() <= 1e-12 * scale {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..6 {
            let f = a[row][col] / a[col][col];
            for c in col..6 {
                a[row][c] -= f * a[col][c];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for row in (0..6).rev() {
        let s: f64 = (row + 1..6).map(|c| a[row][c] * x[c]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levi_civita_is_antisymmetric() {
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..3 {
                    assert_eq!(levi_civita(i, j, k), -levi_civita(j, i, k));
                    assert_eq!(levi_civita(i, j, k), levi_civita(j, k, i));
                }
            }
        }
        assert_eq!(levi_civita(0, 1, 2), 1.0);
    }

    #[test]
    fn singular_positions_have_no_fit() {
        // All on a line: the fit is underdetermined.
        let rel: Vec<[f64; 3]> = (0..10).map(|i| [i as f64 - 4.5, 0.0, 0.0]).collect();
        let vel = vec![[0.0; 3]; 10];
        assert!(fit_symmetric_deformation(&rel, &vel, &[1.0; 10]).is_none());
    }
}
