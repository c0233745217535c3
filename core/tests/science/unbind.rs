//! Unbinding (§3 of the paper) and the Barnes–Hut potential tree: closed-form two-body cases,
//! sampled Plummer spheres with interlopers, re-entry after a frame shift, the Hubble-flow term,
//! tree accuracy against direct summation, determinism across thread counts, bad input, and
//! halo-by-halo agreement with the independent reference on the GADGET-4 fixture.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufReader;
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ttt_core::halo::tree::{self, PotentialTree, TreeError};
use ttt_core::halo::unbind::{Change, Epoch, UnbindError, UnbindParams, Unbound, unbind_group};
use ttt_core::periodic;
use ttt_core::progress::{NoProgress, Progress};
use ttt_core::snapshot::{ParticleMass, Snapshot, SnapshotUnits, gadget};
use ttt_core::units::G;

use crate::common::FIXTURE;

/// z = 0 in an Einstein–de Sitter model: H = 100 km/s per Mpc/h.
const TODAY: Epoch = Epoch {
    scale_factor: 1.0,
    hubble: 100.0,
};

/// A group: positions (Mpc/h), velocities (km/s), masses (M☉/h).
#[derive(Clone, Default)]
struct Group {
    pos: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
    mass: Vec<f64>,
}

impl Group {
    fn push(&mut self, x: [f64; 3], v: [f64; 3], m: f64) -> usize {
        self.pos.push(x);
        self.vel.push(v);
        self.mass.push(m);
        self.pos.len() - 1
    }

    fn len(&self) -> usize {
        self.pos.len()
    }

    fn unbind(&self, epoch: Epoch, params: &UnbindParams) -> Unbound {
        unbind_group(&self.pos, &self.vel, &self.mass, epoch, params, &NoProgress)
            .expect("unbinding")
    }
}

fn unit_vector(rng: &mut ChaCha8Rng) -> [f64; 3] {
    let z: f64 = rng.random_range(-1.0..1.0);
    let phi = rng.random_range(0.0..std::f64::consts::TAU);
    let s = (1.0 - z * z).sqrt();
    [s * phi.cos(), s * phi.sin(), z]
}

/// A Plummer sphere of `n` particles, total mass `m_tot`, scale radius `b`, truncated at
/// `r_max`, centred on the origin. Velocities follow the isotropic distribution function
/// (Aarseth, Hénon & Wielen 1974) times `v_scale` < 1, so every particle is bound by a wide
/// margin: E ≤ v_scale²·|Φ_Plummer| − |Φ|.
fn plummer(n: usize, m_tot: f64, b: f64, r_max: f64, v_scale: f64, seed: u64) -> Group {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let m = m_tot / n as f64;
    let mut g = Group::default();
    while g.len() < n {
        let u: f64 = rng.random_range(1e-12..1.0);
        let r = b / (u.powf(-2.0 / 3.0) - 1.0).sqrt();
        if r > r_max {
            continue;
        }
        let q = loop {
            let q: f64 = rng.random();
            let y: f64 = rng.random_range(0.0..0.1);
            if y < q * q * (1.0 - q * q).powf(3.5) {
                break q;
            }
        };
        let v_esc = (2.0 * G * m_tot / (r * r + b * b).sqrt()).sqrt();
        let x = unit_vector(&mut rng).map(|c| r * c);
        let v = unit_vector(&mut rng).map(|c| v_scale * q * v_esc * c);
        g.push(x, v, m);
    }
    g
}

/// The softened potentials by the definition, one pair at a time: the reference for the tree.
fn brute_force(pos: &[[f64; 3]], mass: &[f64], eps: f64) -> Vec<f64> {
    (0..pos.len())
        .map(|i| {
            -G * (0..pos.len())
                .filter(|&j| j != i)
                .map(|j| {
                    let r2: f64 = (0..3).map(|d| (pos[i][d] - pos[j][d]).powi(2)).sum();
                    mass[j] / (r2 + eps * eps).sqrt()
                })
                .sum::<f64>()
        })
        .collect()
}

fn relative_rms(approx: &[f64], exact: &[f64]) -> f64 {
    let num: f64 = approx.iter().zip(exact).map(|(a, e)| (a - e).powi(2)).sum();
    let den: f64 = exact.iter().map(|e| e * e).sum();
    (num / den).sqrt()
}

fn max_relative(approx: &[f64], exact: &[f64]) -> f64 {
    approx
        .iter()
        .zip(exact)
        .map(|(a, e)| ((a - e) / e).abs())
        .fold(0.0, f64::max)
}

/// A named particle set: positions and masses.
type NamedSet = (&'static str, Vec<[f64; 3]>, Vec<f64>);

/// Uniform in a cube, a Plummer sphere with a dense satellite, and a clump of coincident
/// particles: the three regimes of the tree (shallow, deep and degenerate cells).
fn test_sets() -> Vec<NamedSet> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let uniform: Vec<[f64; 3]> = (0..3000)
        .map(|_| [0, 1, 2].map(|_| rng.random_range(0.0..1.0)))
        .collect();
    let mut clustered = plummer(2500, 1e12, 0.03, 0.5, 0.0, 12);
    let satellite = plummer(400, 1e11, 0.005, 0.05, 0.0, 13);
    for x in &satellite.pos {
        clustered.push([x[0] + 0.2, x[1] - 0.1, x[2]], [0.0; 3], 1e11 / 400.0);
    }
    for _ in 0..30 {
        clustered.push([0.1, 0.1, 0.1], [0.0; 3], 4e8);
    }
    let mut masses = vec![4e8; uniform.len()];
    for (i, m) in masses.iter_mut().enumerate() {
        *m *= 1.0 + (i % 7) as f64 * 0.1;
    }
    vec![
        ("uniform", uniform, masses),
        ("clustered", clustered.pos, clustered.mass),
    ]
}

#[test]
fn direct_sums_are_bit_for_bit_the_plain_loop_in_index_order() {
    // The sums run eight targets at a time and, where the processor has them, on AVX2 or
    // AVX-512 vectors: none of that may change a bit of any potential.
    for (name, pos, mass) in test_sets() {
        for eps in [0.005, 0.3] {
            let plain = brute_force(&pos, &mass, eps);
            let direct = tree::direct_potentials(&pos, &mass, eps, &NoProgress).unwrap();
            let differ = plain
                .iter()
                .zip(&direct)
                .filter(|(a, b)| a.to_bits() != b.to_bits());
            assert_eq!(differ.count(), 0, "{name}, ε = {eps}");
        }
    }
}

#[test]
fn tree_potentials_match_direct_summation() {
    let eps = 0.005;
    for (name, pos, mass) in test_sets() {
        let exact = brute_force(&pos, &mass, eps);
        let direct = tree::direct_potentials(&pos, &mass, eps, &NoProgress).unwrap();
        assert!(
            max_relative(&direct, &exact) < 1e-12,
            "{name}: direct summation"
        );
        let t = PotentialTree::new(&pos, &mass, eps).unwrap();
        assert!(max_relative(&t.potentials(0.0).unwrap(), &exact) < 1e-12);
        let mut last = f64::INFINITY;
        for (theta, rms_bound, max_bound) in
            [(0.7, 3e-4, 1.5e-3), (0.5, 1e-4, 5e-4), (0.3, 2e-5, 1e-4)]
        {
            let psi = t.potentials(theta).unwrap();
            let rms = relative_rms(&psi, &exact);
            let max = max_relative(&psi, &exact);
            eprintln!("{name}: θ = {theta}: relative RMS {rms:.2e}, max {max:.2e}");
            assert!(rms < rms_bound, "{name} θ = {theta}: RMS {rms:e}");
            assert!(max < max_bound, "{name} θ = {theta}: max {max:e}");
            assert!(rms < last, "{name}: error does not fall with θ");
            last = rms;
        }
        assert_eq!(
            tree::potentials(&pos, &mass, eps, 0.5).unwrap(),
            t.potentials(0.5).unwrap()
        );
    }
}

#[test]
fn tree_handles_coincident_and_degenerate_sets() {
    let eps = 0.01;
    // 40 particles at one point: every cell down to the depth limit holds all of them.
    let pos = vec![[0.3, -0.2, 1.0]; 40];
    let mass: Vec<f64> = (0..40).map(|i| 1e9 * (1.0 + i as f64)).collect();
    let total: f64 = mass.iter().sum();
    let psi = tree::potentials(&pos, &mass, eps, 0.5).unwrap();
    for (p, m) in psi.iter().zip(&mass) {
        let expected = -G * (total - m) / eps;
        assert!(((p - expected) / expected).abs() < 1e-13);
    }
    // Two particles: the softened pair potential exactly.
    let r = 0.02;
    let psi = tree::potentials(&[[0.0; 3], [r, 0.0, 0.0]], &[1e10, 3e10], eps, 0.5).unwrap();
    let kernel = 1.0 / (r * r + eps * eps).sqrt();
    assert!((psi[0] / (-G * 3e10 * kernel) - 1.0).abs() < 1e-14);
    assert!((psi[1] / (-G * 1e10 * kernel) - 1.0).abs() < 1e-14);
    // None and one.
    assert!(tree::potentials(&[], &[], eps, 0.5).unwrap().is_empty());
    assert_eq!(
        tree::potentials(&[[1.0; 3]], &[1.0], eps, 0.5).unwrap(),
        [0.0]
    );
    // Collinear and planar sets: zero extent in some dimensions.
    let line: Vec<[f64; 3]> = (0..200).map(|i| [i as f64 * 1e-3, 0.0, 0.0]).collect();
    let plane: Vec<[f64; 3]> = (0..400)
        .map(|i| [(i % 20) as f64 * 0.01, (i / 20) as f64 * 0.01, 0.0])
        .collect();
    for pos in [line, plane] {
        let mass = vec![1e9; pos.len()];
        let psi = tree::potentials(&pos, &mass, eps, 0.5).unwrap();
        assert!(relative_rms(&psi, &brute_force(&pos, &mass, eps)) < 2e-4);
    }
}

#[test]
fn tree_rejects_bad_input() {
    let ok = [[0.0; 3], [1.0; 3]];
    let is_invalid = |r: Result<Vec<f64>, TreeError>, field: &str| {
        assert!(
            matches!(&r, Err(TreeError::Invalid { field: f, .. }) if *f == field),
            "{field}: {r:?}"
        );
    };
    is_invalid(tree::potentials(&ok, &[1.0], 0.1, 0.5), "mass");
    is_invalid(
        tree::potentials(&[[f64::NAN; 3], [0.0; 3]], &[1.0, 1.0], 0.1, 0.5),
        "pos",
    );
    is_invalid(tree::potentials(&ok, &[1.0, -1.0], 0.1, 0.5), "mass");
    is_invalid(
        tree::potentials(&ok, &[1.0, f64::INFINITY], 0.1, 0.5),
        "mass",
    );
    is_invalid(tree::potentials(&ok, &[1.0, 1.0], 0.0, 0.5), "softening");
    is_invalid(
        tree::potentials(&ok, &[1.0, 1.0], f64::NAN, 0.5),
        "softening",
    );
    is_invalid(
        tree::potentials(&ok, &[1.0, 1.0], 0.1, -0.1),
        "opening_angle",
    );
    is_invalid(
        tree::potentials(&ok, &[1.0, 1.0], 0.1, f64::NAN),
        "opening_angle",
    );
}

/// A progress handle that asks to stop.
struct Stop;

impl Progress for Stop {
    fn is_cancelled(&self) -> bool {
        true
    }
}

/// Counts reports, to see that long stages report at all.
#[derive(Default)]
struct Count(AtomicUsize);

impl Progress for Count {
    fn report(&self, _stage: &str, _fraction: f64) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
}

#[test]
fn cancellation_stops_every_stage() {
    let g = plummer(300, 1e12, 0.03, 0.2, 0.5, 3);
    let t = PotentialTree::new(&g.pos, &g.mass, 0.01).unwrap();
    assert!(matches!(
        t.potentials_with_progress(0.5, &Stop),
        Err(TreeError::Cancelled(_))
    ));
    assert!(matches!(
        tree::direct_potentials(&g.pos, &g.mass, 0.01, &Stop),
        Err(TreeError::Cancelled(_))
    ));
    for direct_max in [0, usize::MAX] {
        let params = UnbindParams {
            direct_max,
            ..UnbindParams::new(0.01)
        };
        let r = unbind_group(&g.pos, &g.vel, &g.mass, TODAY, &params, &Stop);
        assert!(matches!(r, Err(UnbindError::Cancelled(_))), "{r:?}");
        let count = Count::default();
        unbind_group(&g.pos, &g.vel, &g.mass, TODAY, &params, &count).unwrap();
        assert!(count.0.load(Ordering::Relaxed) > 0);
    }
}

#[test]
fn a_bound_plummer_sphere_loses_nothing() {
    let g = plummer(2000, 1e12, 0.03, 0.15, 0.6, 1);
    for direct_max in [usize::MAX, 0] {
        let params = UnbindParams {
            direct_max,
            ..UnbindParams::new(0.003)
        };
        let u = g.unbind(TODAY, &params);
        assert_eq!(u.bound, (0..g.len()).collect::<Vec<_>>());
        assert_eq!((u.iterations, u.converged), (0, true));
        assert!(u.changes.is_empty());
    }
}

#[test]
fn fast_interlopers_and_only_they_are_removed() {
    let mut g = plummer(1500, 1e12, 0.03, 0.15, 0.6, 2);
    let n_core = g.len();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    // Escape speed from the centre is sqrt(2GM/b) ≈ 535 km/s; these move at 5000 km/s.
    for k in 0..6 {
        let x = unit_vector(&mut rng).map(|c| 0.02 * (k + 1) as f64 * c);
        let v = unit_vector(&mut rng).map(|c| 5000.0 * c);
        g.push(x, v, 1e12 / 1500.0);
    }
    // Interlopers interleaved with the core, so that indices are not trivially sorted.
    let perm: Vec<usize> = {
        let mut p: Vec<usize> = (0..g.len()).collect();
        for i in (1..p.len()).rev() {
            p.swap(i, rng.random_range(0..=i));
        }
        p
    };
    let shuffled = Group {
        pos: perm.iter().map(|&i| g.pos[i]).collect(),
        vel: perm.iter().map(|&i| g.vel[i]).collect(),
        mass: perm.iter().map(|&i| g.mass[i]).collect(),
    };
    let expected: Vec<usize> = (0..perm.len()).filter(|&k| perm[k] < n_core).collect();
    let mut results = Vec::new();
    for direct_max in [usize::MAX, 0] {
        let params = UnbindParams {
            direct_max,
            ..UnbindParams::new(0.003)
        };
        let u = shuffled.unbind(TODAY, &params);
        assert_eq!(u.bound, expected, "direct_max = {direct_max}");
        assert_eq!((u.iterations, u.removals(), u.reentries()), (6, 6, 0));
        assert!(u.converged);
        results.push(u);
    }
    // The tree and direct summation take the same steps when nothing is marginal.
    assert_eq!(results[0].changes, results[1].changes);
}

#[test]
fn a_particle_unbound_only_by_a_dragged_frame_reenters() {
    // A cold Plummer core, a heavy fast particle H at its centre dragging v_cm, and a light
    // particle S at rest far out. In the dragged frame S is more unbound than H and leaves
    // first; H leaves next; in the core's own frame S is bound and comes back.
    let core = plummer(400, 1e12, 0.05, 0.15, 0.0, 5);
    let mut g = core.clone();
    let com = {
        let m: f64 = core.mass.iter().sum();
        [0, 1, 2].map(|d| {
            core.pos
                .iter()
                .zip(&core.mass)
                .map(|(x, w)| w * x[d])
                .sum::<f64>()
                / m
        })
    };
    let m_h = 0.54e12;
    let h = g.push(com, [0.0; 3], m_h);
    let s = g.push([com[0] + 1.0, com[1], com[2]], [0.0; 3], 1e8);
    let eps = 0.005;
    let params = UnbindParams {
        hubble_flow: false,
        ..UnbindParams::new(eps)
    };
    // Choose V from the actual potentials so that E_S > E_H > 0 at the first pass, with the
    // widest margins: v_cm = f V with f = m_H / M, E_H = ½(1 − f)²V² − P_H, E_S = ½f²V² − P_S.
    let psi = tree::direct_potentials(&g.pos, &g.mass, eps, &NoProgress).unwrap();
    let (p_h, p_s) = (-psi[h], -psi[s]);
    let f = m_h / g.mass.iter().sum::<f64>();
    let lo = (2.0 * p_h / (1.0 - f).powi(2)).max(2.0 * p_s / (f * f));
    let hi = 2.0 * (p_h - p_s) / (1.0 - 2.0 * f);
    assert!(lo < 0.9 * hi, "no room for the scenario: {lo} {hi}");
    let v = (lo * hi).sqrt().sqrt();
    g.vel[h] = [0.0, v, 0.0];
    // The core stays bound in the dragged frame: ½ f²V² is below every core potential.
    assert!(0.5 * (f * v).powi(2) < -psi[..core.len()].iter().fold(f64::MIN, |a, &b| a.max(b)));

    let u = g.unbind(TODAY, &params);
    assert_eq!(
        u.changes,
        [
            Change::Left { pass: 0, index: s },
            Change::Left { pass: 1, index: h },
            Change::Reentered { pass: 2, index: s },
        ]
    );
    let mut expected: Vec<usize> = (0..core.len()).collect();
    expected.push(s);
    assert_eq!(u.bound, expected);
    assert_eq!((u.iterations, u.converged), (3, true));
}

#[test]
fn the_hubble_flow_term_unbinds_and_binds_outer_particles() {
    let core = plummer(300, 1e12, 0.03, 0.15, 0.5, 6);
    let n = core.len();
    let r = 1.5;
    // G M / r ≈ 2870 (km/s)², H r = 150 km/s: ½(H r)² = 11250 (km/s)².
    let with = UnbindParams::new(0.005);
    let without = UnbindParams {
        hubble_flow: false,
        ..with
    };
    let all: Vec<usize> = (0..=n).collect();
    let core_only: Vec<usize> = (0..n).collect();

    // At rest (peculiar) far out: bound by gravity alone, carried away by the Hubble flow.
    let mut g = core.clone();
    g.push([r, 0.0, 0.0], [0.0; 3], 1e8);
    assert_eq!(g.unbind(TODAY, &without).bound, all);
    assert_eq!(g.unbind(TODAY, &with).bound, core_only);

    // Falling in at the Hubble speed: physically at rest with respect to the core, so bound
    // with the term and unbound (fast peculiar motion) without it.
    let mut g = core.clone();
    g.push([r, 0.0, 0.0], [-100.0 * r, 0.0, 0.0], 1e8);
    assert_eq!(g.unbind(TODAY, &with).bound, all);
    assert_eq!(g.unbind(TODAY, &without).bound, core_only);

    // At a = 1/4 the term is a·H(a)·Δx with H = 100 a^(−3/2): twice today's for the same Δx.
    let early = Epoch {
        scale_factor: 0.25,
        hubble: 800.0,
    };
    let mut g = core.clone();
    g.push([r, 0.0, 0.0], [-200.0 * r, 0.0, 0.0], 1e8);
    assert_eq!(g.unbind(early, &with).bound, all);
    assert_eq!(g.unbind(early, &without).bound, core_only);
}

#[test]
fn softening_and_scale_factor_enter_the_pair_potential() {
    // Two equal masses at comoving distance r with ε = r: Φ = −G m / (a·sqrt(r² + ε²)), and in
    // the centre-of-mass frame each moves at Δv/2. E = ½(Δv/2)² + Φ changes sign at
    // Δv = 2 sqrt(2|Φ|); 2 % either side decides.
    let (m, r, eps) = (1e11, 0.02, 0.02);
    let a = 0.5;
    let epoch = Epoch {
        scale_factor: a,
        hubble: 100.0 * a.powf(-1.5),
    };
    let params = UnbindParams {
        hubble_flow: false,
        ..UnbindParams::new(eps)
    };
    let phi = G * m / (a * (r * r + eps * eps).sqrt());
    let pair = |dv: f64| Group {
        pos: vec![[0.0; 3], [r, 0.0, 0.0]],
        vel: vec![[0.0, 0.5 * dv, 0.0], [0.0, -0.5 * dv, 0.0]],
        mass: vec![m, m],
    };
    let critical = 2.0 * (2.0 * phi).sqrt();
    let bound = pair(critical * 0.99).unbind(epoch, &params);
    assert_eq!((bound.bound, bound.iterations), (vec![0, 1], 0));
    // Unbound: one leaves (the lower index, the energies being equal), and a single particle
    // is not a bound group.
    let unbound = pair(critical * 1.01).unbind(epoch, &params);
    assert!(unbound.bound.is_empty() && unbound.converged);
    assert_eq!(unbound.changes, [Change::Left { pass: 0, index: 0 }]);
    // Without softening the pair would be bound; at a = 1 it would be unbound.
    assert!(0.5 * (0.505 * critical).powi(2) < G * m / (a * r));
    let today = pair(critical * 0.99).unbind(TODAY, &params);
    assert!(today.bound.is_empty());
}

#[test]
fn bad_input_is_an_error_and_tiny_groups_are_not_bound() {
    let g = plummer(10, 1e11, 0.03, 0.1, 0.5, 7);
    let params = UnbindParams::new(0.01);
    let run = |pos: &[[f64; 3]], vel: &[[f64; 3]], mass: &[f64], epoch: Epoch, p: &UnbindParams| {
        unbind_group(pos, vel, mass, epoch, p, &NoProgress)
    };
    let field_of = |r: Result<Unbound, UnbindError>| match r {
        Err(UnbindError::Invalid { field, .. }) => field,
        other => panic!("expected an error, got {other:?}"),
    };
    assert_eq!(
        field_of(run(&g.pos, &g.vel[1..], &g.mass, TODAY, &params)),
        "vel"
    );
    assert_eq!(
        field_of(run(&g.pos, &g.vel, &g.mass[1..], TODAY, &params)),
        "mass"
    );
    let mut bad = g.clone();
    bad.pos[3][1] = f64::NAN;
    assert_eq!(
        field_of(run(&bad.pos, &g.vel, &g.mass, TODAY, &params)),
        "pos"
    );
    let mut bad = g.clone();
    bad.vel[4][2] = f64::INFINITY;
    assert_eq!(
        field_of(run(&g.pos, &bad.vel, &g.mass, TODAY, &params)),
        "vel"
    );
    for m in [0.0, -1.0, f64::NAN] {
        let mut bad = g.clone();
        bad.mass[5] = m;
        assert_eq!(
            field_of(run(&g.pos, &g.vel, &bad.mass, TODAY, &params)),
            "mass"
        );
    }
    for eps in [0.0, -0.01, f64::NAN, f64::INFINITY] {
        let p = UnbindParams::new(eps);
        assert_eq!(
            field_of(run(&g.pos, &g.vel, &g.mass, TODAY, &p)),
            "softening_mpc_h"
        );
        assert!(p.validate().is_err());
    }
    for theta in [0.0, -0.5, f64::NAN] {
        let p = UnbindParams {
            opening_angle: theta,
            ..params
        };
        assert_eq!(
            field_of(run(&g.pos, &g.vel, &g.mass, TODAY, &p)),
            "opening_angle"
        );
    }
    for a in [0.0, -1.0, f64::NAN] {
        let epoch = Epoch {
            scale_factor: a,
            hubble: 100.0,
        };
        assert_eq!(
            field_of(run(&g.pos, &g.vel, &g.mass, epoch, &params)),
            "scale_factor"
        );
    }
    let epoch = Epoch {
        scale_factor: 1.0,
        hubble: f64::NAN,
    };
    assert_eq!(
        field_of(run(&g.pos, &g.vel, &g.mass, epoch, &params)),
        "hubble"
    );
    // Errors are checked before the size shortcut, so empty input with bad parameters fails.
    assert!(run(&[], &[], &[], TODAY, &UnbindParams::new(0.0)).is_err());

    for n in [0, 1] {
        let u = run(&g.pos[..n], &g.vel[..n], &g.mass[..n], TODAY, &params).unwrap();
        assert!(
            u.bound.is_empty() && u.converged && u.changes.is_empty(),
            "{n}: {u:?}"
        );
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // Large enough for the parallel paths of every pass.
    let mut g = plummer(20_000, 1e13, 0.1, 0.5, 0.6, 8);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..5 {
        let x = unit_vector(&mut rng).map(|c| 0.1 * c);
        g.push(x, unit_vector(&mut rng).map(|c| 1e4 * c), 5e8);
    }
    let params = UnbindParams {
        direct_max: 0,
        ..UnbindParams::new(0.01)
    };
    let small = plummer(2000, 1e12, 0.03, 0.2, 0.5, 9);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            (
                g.unbind(TODAY, &params),
                tree::potentials(&g.pos, &g.mass, 0.01, 0.5).unwrap(),
                tree::direct_potentials(&small.pos, &small.mass, 0.01, &NoProgress).unwrap(),
            )
        })
    };
    let one = run(1);
    assert_eq!(one.0.bound.len(), 20_000);
    assert_eq!(one, run(3));
}

// ---------------------------------------------------------------------------------------------
// The GADGET-4 fixture against the independent reference.

const BOX: f64 = 10.56875;
const NSIDE: u64 = 32;

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Periodic friends-of-friends by a cell list and union–find: pairs at distance ≤ `link`
/// (minimum image) are friends. Returns groups of at least `min_group` members, each sorted by
/// ID, and the number of friend pairs.
fn fof(pos: &[[f64; 3]], ids: &[u64], link: f64, min_group: usize) -> (Vec<Vec<usize>>, usize) {
    let nc = ((BOX / link).floor() as usize).clamp(3, 64);
    let cell_of = |x: &[f64; 3]| x.map(|c| ((c / BOX * nc as f64) as usize).min(nc - 1));
    let mut cells: HashMap<[usize; 3], Vec<usize>> = HashMap::new();
    for (i, x) in pos.iter().enumerate() {
        cells.entry(cell_of(x)).or_default().push(i);
    }
    let mut parent: Vec<usize> = (0..pos.len()).collect();
    let mut pairs = 0;
    for (i, x) in pos.iter().enumerate() {
        let c = cell_of(x);
        for off in 0..27 {
            let o = [off % 3, off / 3 % 3, off / 9].map(|k| k as isize - 1);
            let key = [0, 1, 2].map(|d| (c[d] as isize + o[d]).rem_euclid(nc as isize) as usize);
            for &j in cells.get(&key).into_iter().flatten() {
                if j <= i {
                    continue;
                }
                let s = periodic::separation(x, &pos[j], BOX);
                if s[0] * s[0] + s[1] * s[1] + s[2] * s[2] <= link * link {
                    pairs += 1;
                    let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
                    if ri != rj {
                        parent[ri.max(rj)] = ri.min(rj);
                    }
                }
            }
        }
    }
    let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
    for i in 0..pos.len() {
        let r = find(&mut parent, i);
        groups.entry(r).or_default().push(i);
    }
    let mut groups: Vec<Vec<usize>> = groups
        .into_values()
        .filter(|g| g.len() >= min_group)
        .map(|mut g| {
            g.sort_by_key(|&i| ids[i]);
            g
        })
        .collect();
    groups.sort_by_key(|g| (std::cmp::Reverse(g.len()), ids[g[0]]));
    (groups, pairs)
}

/// The mean Lagrangian position of particles `ids`, unwrapped around the first (lowest) ID.
fn mean_lagrangian(ids: &[u64]) -> [f64; 3] {
    let q = |id: u64| {
        let k = id - 1;
        [k / (NSIDE * NSIDE), k / NSIDE % NSIDE, k % NSIDE].map(|c| c as f64 * BOX / NSIDE as f64)
    };
    let q0 = q(ids[0]);
    let unwrapped =
        periodic::unwrap_around(&ids.iter().map(|&i| q(i)).collect::<Vec<_>>(), &q0, BOX);
    [0, 1, 2].map(|d| unwrapped.iter().map(|x| x[d]).sum::<f64>() / ids.len() as f64)
}

struct RefHalo {
    n_fof: usize,
    n_bound: usize,
    qbar: [f64; 3],
}

fn reference(rel: &str) -> Vec<RefHalo> {
    let text = std::fs::read_to_string(format!("{FIXTURE}reference/{rel}")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (nf, nb, qx) = (col("n_fof"), col("n_bound"), col("qbar_x"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            RefHalo {
                n_fof: f[nf].parse().unwrap(),
                n_bound: f[nb].parse().unwrap(),
                qbar: [0, 1, 2].map(|d| f[qx + d].parse().unwrap()),
            }
        })
        .collect()
}

fn periodic_distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let s = periodic::separation(a, b, BOX);
    (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt()
}

#[test]
fn fixture_haloes_match_the_reference_unbinding() {
    let path = format!("{FIXTURE}format1/snapshot_005");
    let (file, _) = gadget::read_file(&mut BufReader::new(File::open(path).unwrap())).unwrap();
    let snap = Snapshot::from_gadget(file, &SnapshotUnits::default(), 1).unwrap();
    assert!((snap.box_mpc_h - BOX).abs() < 1e-12 && snap.scale_factor == 1.0);
    let ParticleMass::Uniform(m) = snap.mass else {
        panic!("the fixture has one particle mass");
    };
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{FIXTURE}reference/unbound/summary.json")).unwrap(),
    )
    .unwrap();
    let meta = &summary["meta"];
    assert_eq!(meta["particle_mass"].as_f64(), Some(m));

    let link = 0.2 * BOX / NSIDE as f64;
    let (groups, pairs) = fof(&snap.pos, &snap.ids, link, 20);
    // The reference's own pair count and group count, and GADGET-4's group lengths.
    assert_eq!((pairs, groups.len()), (152_705, 80));
    let gadget_lengths: Vec<usize> =
        std::fs::read_to_string(format!("{FIXTURE}fof_grouplen_z0.txt"))
            .unwrap()
            .lines()
            .map(|l| l.trim().parse().unwrap())
            .collect();
    assert_eq!(
        groups.iter().map(Vec::len).collect::<Vec<_>>(),
        gadget_lengths
    );

    let fof_only = reference("fof-only/haloes.csv");
    let unbound = reference("unbound/haloes.csv");
    let a = snap.scale_factor;
    let epoch = Epoch {
        scale_factor: a,
        hubble: 100.0 * a.powf(-1.5),
    };
    let params = UnbindParams::new(0.011);
    assert!(groups.iter().all(|g| g.len() <= params.direct_max));
    let tree_params = UnbindParams {
        direct_max: 0,
        ..params
    };
    let (mut matched, mut iterations) = (0, 0);
    let mut report = Vec::new();
    for g in groups.iter().filter(|g| g.len() > 100) {
        let ids: Vec<u64> = g.iter().map(|&i| snap.ids[i]).collect();
        // Which FoF group of the reference this is: same size, same Lagrangian centre.
        let q_fof = mean_lagrangian(&ids);
        let k = fof_only
            .iter()
            .position(|h| h.n_fof == g.len() && periodic_distance(&h.qbar, &q_fof) < 1e-9)
            .expect("the group is in the reference's FoF catalogue");

        let reference_pos = snap.pos[g[0]];
        let members: Vec<[f64; 3]> = g.iter().map(|&i| snap.pos[i]).collect();
        let pos = periodic::unwrap_around(&members, &reference_pos, BOX);
        let vel: Vec<[f64; 3]> = g.iter().map(|&i| snap.vel[i]).collect();
        let mass = vec![m; g.len()];
        let u = unbind_group(&pos, &vel, &mass, epoch, &params, &NoProgress).unwrap();
        assert!(u.converged);
        // The tree's potentials (relative error ~1e-5) take the same steps here.
        let by_tree = unbind_group(&pos, &vel, &mass, epoch, &tree_params, &NoProgress).unwrap();
        assert_eq!(by_tree.changes, u.changes, "n_fof {}", g.len());
        iterations += u.iterations;
        let n_bound = u.bound.len();
        report.push(format!(
            "n_fof {} → n_bound {n_bound} ({} removed, {} re-entered)",
            g.len(),
            u.removals(),
            u.reentries()
        ));
        if n_bound <= 100 {
            // Below the cut: the reference lists it in fof-only only.
            let listed = unbound
                .iter()
                .any(|h| h.n_fof == g.len() && periodic_distance(&h.qbar, &q_fof) < 0.5);
            assert!(!listed && k == unbound.len(), "{report:?}");
            continue;
        }
        // The same bound *set*: its mean Lagrangian position is the reference's.
        let bound_ids: Vec<u64> = u.bound.iter().map(|&b| ids[b]).collect();
        let q_bound = mean_lagrangian(&bound_ids);
        let h = unbound
            .iter()
            .find(|h| h.n_fof == g.len() && periodic_distance(&h.qbar, &q_bound) < 1e-9)
            .unwrap_or_else(|| panic!("no reference halo with this bound set: {report:?}"));
        assert_eq!(h.n_bound, n_bound, "{report:?}");
        matched += 1;
    }
    eprintln!("{}", report.join("\n"));
    eprintln!("{matched} haloes match the reference; {iterations} iterations in all");
    assert_eq!(matched, unbound.len());
    assert_eq!(report.len(), fof_only.len());
    // Every group above the cut was unbound, converged, and took as many steps in all.
    let stats = &meta["unbinding"];
    assert_eq!(
        stats["n_unbound_groups"].as_u64(),
        Some(report.len() as u64)
    );
    assert_eq!(stats["n_not_converged"].as_u64(), Some(0));
    assert_eq!(stats["total_iterations"].as_u64(), Some(iterations as u64));
}
