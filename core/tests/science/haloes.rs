//! The halo catalogue on the real GADGET-4 run, halo by halo against the independent reference
//! implementation, and the catalogue's own physics: angular momentum, the size cut, the
//! periodic boundary.

use ttt_core::cosmology::Cosmology;
use ttt_core::halo::fof::{FofParams, LinkingLength};
use ttt_core::halo::unbind::UnbindParams;
use ttt_core::halo::{Halo, HaloCatalogue, HaloParams, SizeCut, find_haloes, virial_radius};
use ttt_core::progress::NoProgress;
use ttt_core::snapshot::{ParticleMass, Snapshot};
use ttt_core::units::RHO_CRIT_MSUN_H_PER_MPC_H3;

use crate::common::{FIXTURE, snapshot};

fn z0_snapshot() -> Snapshot {
    snapshot("snapshot_005")
}

/// The reference's parameters: b = 0.2, groups of ≥ 20, the run's softening 11 kpc/h, Hubble
/// flow on, 100 < N ≤ 3000.
fn paper_params(unbind: bool) -> HaloParams {
    HaloParams {
        fof: FofParams::new(LinkingLength::Relative(0.2), 20).unwrap(),
        unbind: unbind.then_some(UnbindParams::new(0.011)),
        cut: SizeCut::PAPER,
    }
}

struct Reference {
    n_fof: usize,
    n_bound: usize,
    l_z0: [f64; 3],
}

fn reference(kind: &str) -> Vec<Reference> {
    let text = std::fs::read_to_string(format!("{FIXTURE}reference/{kind}/haloes.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (c_fof, c_bound) = (col("n_fof"), col("n_bound"));
    let c_l = [col("Ltrue_z0_x"), col("Ltrue_z0_y"), col("Ltrue_z0_z")];
    lines
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            Reference {
                n_fof: f[c_fof].parse().unwrap(),
                n_bound: f[c_bound].parse().unwrap(),
                l_z0: c_l.map(|c| f[c].parse().unwrap()),
            }
        })
        .collect()
}

fn norm(v: &[f64; 3]) -> f64 {
    v.iter().map(|c| c * c).sum::<f64>().sqrt()
}

/// Pairs each reference halo with the catalogue halo of the same FoF size whose spin is
/// nearest (two groups share a size), and checks the bound size and spin.
fn compare_with_reference(cat: &HaloCatalogue, refs: &[Reference]) {
    assert_eq!(cat.haloes.len(), refs.len(), "number of selected haloes");
    for r in refs {
        let h: &Halo = cat
            .haloes
            .iter()
            .filter(|h| h.n_fof == r.n_fof)
            .min_by(|a, b| {
                let d = |h: &Halo| norm(&[0, 1, 2].map(|i| h.angular_momentum[i] - r.l_z0[i]));
                d(a).total_cmp(&d(b))
            })
            .unwrap_or_else(|| panic!("no halo with n_fof = {}", r.n_fof));
        assert_eq!(h.n_bound, r.n_bound, "halo of n_fof = {}", r.n_fof);
        let diff = norm(&[0, 1, 2].map(|i| h.angular_momentum[i] - r.l_z0[i]));
        // The files hold single-precision positions and velocities: agree to ~1e-6.
        assert!(
            diff < 1e-5 * norm(&r.l_z0),
            "halo of n_fof = {}: L = {:?}, reference {:?}",
            r.n_fof,
            h.angular_momentum,
            r.l_z0
        );
    }
}

#[test]
fn fof_only_catalogue_matches_the_reference_halo_by_halo() {
    let snap = z0_snapshot();
    let cosmo = Cosmology::einstein_de_sitter(0.5);
    let cat = find_haloes(&snap, &cosmo, &paper_params(false), &NoProgress).unwrap();
    assert_eq!(
        cat.summary.n_fof_groups, 80,
        "GADGET-4 finds 80 groups of ≥ 20"
    );
    compare_with_reference(&cat, &reference("fof-only"));
    for h in &cat.haloes {
        assert_eq!(h.n_fof, h.n_bound);
        assert_eq!(h.removed_fraction, 0.0);
    }
}

#[test]
fn unbound_catalogue_matches_the_reference_halo_by_halo() {
    let snap = z0_snapshot();
    let cosmo = Cosmology::einstein_de_sitter(0.5);
    let cat = find_haloes(&snap, &cosmo, &paper_params(true), &NoProgress).unwrap();
    compare_with_reference(&cat, &reference("unbound"));
    let s = &cat.summary;
    assert_eq!(s.n_selected, cat.haloes.len());
    assert_eq!(s.not_converged, 0);
    // Every FoF group is unbound, so the bins see every halo with n_bound in range.
    let in_bins: usize = s.removed_fraction_by_size.iter().map(|b| b.n_haloes).sum();
    assert_eq!(in_bins, cat.haloes.len());
    for h in &cat.haloes {
        assert!(h.n_bound <= h.n_fof && h.members.len() == h.n_bound);
        assert!(h.members.windows(2).all(|w| w[0] < w[1]));
        assert!(
            h.lambda_prime > 0.0 && h.lambda_prime < 1.0,
            "λ' = {}",
            h.lambda_prime
        );
    }
}

/// A rigidly rotating ring of particles straddling the periodic boundary.
fn rotating_ring(centre: [f64; 3], omega: f64, box_size: f64) -> Snapshot {
    let n = 200;
    let (r, m) = (0.05, 1e10);
    let mut pos = Vec::new();
    let mut vel = Vec::new();
    for i in 0..n {
        let phi = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
        let rr = r * (1.0 + 0.1 * (i % 3) as f64);
        let x = [rr * phi.cos(), rr * phi.sin(), 0.002 * (i % 5) as f64];
        pos.push([0, 1, 2].map(|d| (centre[d] + x[d]).rem_euclid(box_size)));
        // v = ω ẑ × x, plus a bulk motion.
        vel.push([-omega * x[1] + 30.0, omega * x[0] - 20.0, 5.0]);
    }
    Snapshot {
        redshift: 0.0,
        scale_factor: 1.0,
        box_mpc_h: box_size,
        omega_m: 1.0,
        omega_lambda: 0.0,
        h: 0.5,
        particle_type: 1,
        pos,
        vel,
        ids: (1..=n as u64).collect(),
        mass: ParticleMass::Uniform(m),
    }
}

#[test]
fn rigid_rotation_gives_l_equal_i_omega_across_the_periodic_boundary() {
    let box_size = 10.0;
    let omega = 100.0;
    let params = HaloParams {
        fof: FofParams::new(LinkingLength::Absolute(0.01), 20).unwrap(),
        unbind: None,
        cut: SizeCut {
            min_exclusive: 0,
            max_inclusive: None,
        },
    };
    let cosmo = Cosmology::einstein_de_sitter(0.5);
    let inside = find_haloes(
        &rotating_ring([5.0, 5.0, 5.0], omega, box_size),
        &cosmo,
        &params,
        &NoProgress,
    )
    .unwrap();
    let across = find_haloes(
        &rotating_ring([9.99, 0.01, 5.0], omega, box_size),
        &cosmo,
        &params,
        &NoProgress,
    )
    .unwrap();
    assert_eq!(inside.haloes.len(), 1);
    assert_eq!(across.haloes.len(), 1);
    let (h, g) = (&inside.haloes[0], &across.haloes[0]);
    let snap = rotating_ring([5.0, 5.0, 5.0], omega, box_size);
    // L = I·ω about the centre of mass with ω = ω ẑ: L_x = −ω Σ m x z, L_y = −ω Σ m y z,
    // L_z = ω Σ m (x² + y²) (the ring is not quite planar).
    let m = 1e10;
    let cm: [f64; 3] = [0, 1, 2].map(|d| snap.pos.iter().map(|p| p[d]).sum::<f64>() / 200.0);
    let rel: Vec<[f64; 3]> = snap
        .pos
        .iter()
        .map(|p| [0, 1, 2].map(|d| p[d] - cm[d]))
        .collect();
    let expect = [
        -omega * m * rel.iter().map(|r| r[0] * r[2]).sum::<f64>(),
        -omega * m * rel.iter().map(|r| r[1] * r[2]).sum::<f64>(),
        omega * m * rel.iter().map(|r| r[0] * r[0] + r[1] * r[1]).sum::<f64>(),
    ];
    for d in 0..3 {
        assert!(
            (h.angular_momentum[d] - expect[d]).abs() < 1e-9 * expect[2],
            "{:?} vs {expect:?}",
            h.angular_momentum
        );
    }
    // The bulk velocity is the imposed one plus ω ẑ × (centre of mass − ring centre).
    let (dx, dy) = (cm[0] - 5.0, cm[1] - 5.0);
    assert!((h.vel[0] - (30.0 - omega * dy)).abs() < 1e-9);
    assert!((h.vel[1] - (-20.0 + omega * dx)).abs() < 1e-9);
    assert!((h.vel[2] - 5.0).abs() < 1e-9);
    for d in 0..3 {
        assert!(
            (g.angular_momentum[d] - h.angular_momentum[d]).abs() < 1e-6 * h.angular_momentum[2]
        );
    }
    // The centre of mass is wrapped into the box, next to the boundary corner.
    assert!(g.cm[0] > 9.9 && g.cm[1] < 0.1, "{:?}", g.cm);
}

#[test]
fn size_cut_is_exclusive_below_and_inclusive_above() {
    let cut = SizeCut::PAPER;
    assert!(!cut.accepts(100));
    assert!(cut.accepts(101));
    assert!(cut.accepts(3000));
    assert!(!cut.accepts(3001));
    let none = SizeCut {
        min_exclusive: 0,
        max_inclusive: None,
    };
    assert!(!none.accepts(0) && none.accepts(1) && none.accepts(10_000_000));
}

#[test]
fn virial_radius_encloses_178_times_the_mean_density_in_eds() {
    let cosmo = Cosmology::einstein_de_sitter(0.5);
    for a in [0.5, 1.0] {
        let m = 1e12;
        let r = virial_radius(&cosmo, a, m);
        // Physical mean matter density at a: ρ_crit0 a⁻³ (Ω_m = 1).
        let rho_mean = RHO_CRIT_MSUN_H_PER_MPC_H3 / a.powi(3);
        let contrast = m / (4.0 / 3.0 * std::f64::consts::PI * r.powi(3)) / rho_mean;
        let eighteen_pi2 = 18.0 * std::f64::consts::PI.powi(2);
        assert!(
            (contrast / eighteen_pi2 - 1.0).abs() < 1e-9,
            "Δ = {contrast}"
        );
    }
}
