//! The tidal-torque spin against the direct sum a Σ m q′ × v′ for exactly Taylor-expanded flows:
//! this pins the sign and the prefactor of every term.

// Explicit indices mirror the tensor formulas.
#![allow(clippy::needless_range_loop)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ttt_core::torque::tensors::{
    Mat3, Tensor3, fit_symmetric_deformation, inertia, spin_second_order, spin_third_order,
    third_moment,
};

/// An irregular cloud of particles with unequal masses, relative to its centre of mass.
fn cloud(seed: u64, n: usize) -> (Vec<[f64; 3]>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pos: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            [
                rng.random_range(-1.0..1.0) * 1.5,
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0) * 0.6,
            ]
        })
        .collect();
    let mass: Vec<f64> = (0..n).map(|_| rng.random_range(0.5..2.0)).collect();
    let total: f64 = mass.iter().sum();
    let cm: [f64; 3] =
        [0, 1, 2].map(|d| pos.iter().zip(&mass).map(|(p, m)| m * p[d]).sum::<f64>() / total);
    for p in &mut pos {
        for d in 0..3 {
            p[d] -= cm[d];
        }
    }
    (pos, mass)
}

fn random_symmetric(rng: &mut ChaCha8Rng) -> Mat3 {
    let mut d = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in i..3 {
            let v = rng.random_range(-1.0..1.0);
            d[i][j] = v;
            d[j][i] = v;
        }
    }
    d
}

/// A fully symmetric third-derivative tensor (of a potential).
fn random_symmetric3(rng: &mut ChaCha8Rng) -> Tensor3 {
    let mut t = [[[0.0; 3]; 3]; 3];
    for i in 0..3 {
        for j in i..3 {
            for k in j..3 {
                let v = rng.random_range(-1.0..1.0);
                for (a, b, c) in [
                    (i, j, k),
                    (i, k, j),
                    (j, i, k),
                    (j, k, i),
                    (k, i, j),
                    (k, j, i),
                ] {
                    t[a][b][c] = v;
                }
            }
        }
    }
    t
}

fn direct_spin(a: f64, rel: &[[f64; 3]], vel: &[[f64; 3]], mass: &[f64]) -> [f64; 3] {
    let mut l = [0.0; 3];
    for ((q, v), m) in rel.iter().zip(vel).zip(mass) {
        l[0] += a * m * (q[1] * v[2] - q[2] * v[1]);
        l[1] += a * m * (q[2] * v[0] - q[0] * v[2]);
        l[2] += a * m * (q[0] * v[1] - q[1] * v[0]);
    }
    l
}

fn linear_flow(d: &Mat3, q: &[f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|k| (0..3).map(|l| d[k][l] * q[l]).sum())
}

fn quadratic_flow(t: &Tensor3, q: &[f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|k| {
        0.5 * (0..3)
            .flat_map(|l| (0..3).map(move |m| (l, m)))
            .map(|(l, m)| t[k][l][m] * q[l] * q[m])
            .sum::<f64>()
    })
}

fn assert_close(a: &[f64; 3], b: &[f64; 3], what: &str) {
    let scale = b.iter().map(|c| c.abs()).fold(0.0, f64::max);
    assert!(scale > 0.0, "{what}: the test needs a nonzero spin");
    for d in 0..3 {
        assert!(
            (a[d] - b[d]).abs() < 1e-12 * scale,
            "{what}: {a:?} vs {b:?}"
        );
    }
}

#[test]
fn second_order_spin_equals_the_direct_sum_for_a_linear_flow() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for seed in 0..5 {
        let (rel, mass) = cloud(seed, 300);
        let d = random_symmetric(&mut rng);
        let vel: Vec<[f64; 3]> = rel.iter().map(|q| linear_flow(&d, q)).collect();
        let a = 0.0196;
        let predicted = spin_second_order(a, &d, &inertia(&rel, &mass));
        assert_close(
            &predicted,
            &direct_spin(a, &rel, &vel, &mass),
            "second order",
        );
    }
}

#[test]
fn third_order_term_adds_the_quadratic_flow_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (rel, mass) = cloud(9, 400);
    let d = random_symmetric(&mut rng);
    let t = random_symmetric3(&mut rng);
    let vel: Vec<[f64; 3]> = rel
        .iter()
        .map(|q| {
            let (v1, v2) = (linear_flow(&d, q), quadratic_flow(&t, q));
            [v1[0] + v2[0], v1[1] + v2[1], v1[2] + v2[2]]
        })
        .collect();
    let a = 0.5;
    let l2 = spin_second_order(a, &d, &inertia(&rel, &mass));
    let l3 = spin_third_order(a, &t, &third_moment(&rel, &mass));
    let sum = [l2[0] + l3[0], l2[1] + l3[1], l2[2] + l3[2]];
    assert_close(
        &sum,
        &direct_spin(a, &rel, &vel, &mass),
        "second + third order",
    );
    let only3: Vec<[f64; 3]> = rel.iter().map(|q| quadratic_flow(&t, q)).collect();
    assert_close(
        &l3,
        &direct_spin(a, &rel, &only3, &mass),
        "third order alone",
    );
}

#[test]
fn least_squares_fit_recovers_a_linear_flow_and_its_spin() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (rel, mass) = cloud(4, 200);
    let d = random_symmetric(&mut rng);
    let vel: Vec<[f64; 3]> = rel.iter().map(|q| linear_flow(&d, q)).collect();
    let fit = fit_symmetric_deformation(&rel, &vel, &mass).expect("a 3-D cloud");
    for i in 0..3 {
        for j in 0..3 {
            assert!((fit[i][j] - d[i][j]).abs() < 1e-12, "{fit:?} vs {d:?}");
        }
    }
    let i = inertia(&rel, &mass);
    assert_close(
        &spin_second_order(0.02, &fit, &i),
        &direct_spin(0.02, &rel, &vel, &mass),
        "spin of the fitted tensor",
    );
}

#[test]
fn isotropic_proto_halo_gets_no_tidal_torque() {
    // A cube of points symmetric under axis permutations and reflections: I ∝ identity, so
    // ε_ijk 𝒟_kl I_lj = ε_ijk 𝒟_kj = 0 for any symmetric 𝒟.
    let mut rel = Vec::new();
    for i in -3..=3 {
        for j in -3..=3 {
            for k in -3..=3 {
                rel.push([i as f64, j as f64, k as f64]);
            }
        }
    }
    let mass = vec![1.0; rel.len()];
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let d = random_symmetric(&mut rng);
    let l = spin_second_order(1.0, &d, &inertia(&rel, &mass));
    let scale: f64 = inertia(&rel, &mass)[0][0];
    assert!(l.iter().all(|c| c.abs() < 1e-12 * scale), "{l:?}");
}

#[test]
fn spin_rotates_with_the_configuration() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (rel, mass) = cloud(7, 250);
    let d = random_symmetric(&mut rng);
    // A rotation about z by 0.7 rad, then about x by −1.1 rad.
    let (c1, s1, c2, s2) = (0.7f64.cos(), 0.7f64.sin(), (-1.1f64).cos(), (-1.1f64).sin());
    let rz = [[c1, -s1, 0.0], [s1, c1, 0.0], [0.0, 0.0, 1.0]];
    let rx = [[1.0, 0.0, 0.0], [0.0, c2, -s2], [0.0, s2, c2]];
    let r = mul(&rx, &rz);
    let rt = transpose(&r);
    let rel_r: Vec<[f64; 3]> = rel.iter().map(|q| apply(&r, q)).collect();
    let d_r = mul(&mul(&r, &d), &rt);
    let l = spin_second_order(1.0, &d, &inertia(&rel, &mass));
    let l_r = spin_second_order(1.0, &d_r, &inertia(&rel_r, &mass));
    assert_close(&l_r, &apply(&r, &l), "rotated spin");
}

fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(a: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn apply(a: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| (0..3).map(|k| a[i][k] * v[k]).sum())
}
