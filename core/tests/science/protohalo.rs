//! Proto-haloes of the real GADGET-4 run against the independent reference, halo by halo:
//! Lagrangian centres, the true spin at z = 50, and the fit-total TTT spin.

use ttt_core::cosmology::Cosmology;
use ttt_core::halo::fof::{FofParams, LinkingLength};
use ttt_core::halo::unbind::UnbindParams;
use ttt_core::halo::{HaloParams, SizeCut, find_haloes};
use ttt_core::periodic::min_image;
use ttt_core::progress::NoProgress;
use ttt_core::snapshot::ids::IdIndex;
use ttt_core::stats::{angle_deg, norm_ratio, summarize};
use ttt_core::torque::protohalo::{
    ProtoHalo, centred, mass_weighted_mean, self_gravity_velocity, true_spin,
};
use ttt_core::torque::tensors::{fit_symmetric_deformation, spin_second_order, spin_third_order};
use ttt_core::torque::tophat::{DisplacementField, symmetric_eigenvalues};

use crate::common::{FIXTURE, snapshot};

struct Row {
    n_fof: usize,
    q_bar: [f64; 3],
    l_ic: [f64; 3],
    l_fit: [f64; 3],
    l_ext: [f64; 3],
    l_tophat: [f64; 3],
    l_tophat_3rd: [f64; 3],
    delta0: f64,
    lambda1: f64,
    l_z0: [f64; 3],
}

fn reference() -> Vec<Row> {
    let text = std::fs::read_to_string(format!("{FIXTURE}reference/unbound/haloes.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let vec3 = |f: &[&str], prefix: &str| -> [f64; 3] {
        ["x", "y", "z"].map(|c| f[col(&format!("{prefix}_{c}"))].parse().unwrap())
    };
    lines
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            Row {
                n_fof: f[col("n_fof")].parse().unwrap(),
                q_bar: vec3(&f, "qbar"),
                l_ic: vec3(&f, "Ltrue_z50"),
                l_fit: vec3(&f, "Lm2"),
                l_ext: vec3(&f, "Lm3"),
                l_tophat: vec3(&f, "Lm1"),
                l_tophat_3rd: vec3(&f, "Lm1_3rd"),
                delta0: f[col("delta0")].parse().unwrap(),
                lambda1: f[col("lambda1")].parse().unwrap(),
                l_z0: vec3(&f, "Ltrue_z0"),
            }
        })
        .collect()
}

fn rel_diff(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let d: f64 = (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
    d / b.iter().map(|c| c * c).sum::<f64>().sqrt()
}

#[test]
fn proto_haloes_match_the_reference_halo_by_halo() {
    let (ic, z0) = (snapshot("snapshot_000"), snapshot("snapshot_005"));
    let l = ic.box_mpc_h;
    let params = HaloParams {
        fof: FofParams::new(LinkingLength::Relative(0.2), 20).unwrap(),
        unbind: Some(UnbindParams::new(0.011)),
        cut: SizeCut::PAPER,
    };
    let cat = find_haloes(
        &z0,
        &Cosmology::einstein_de_sitter(0.5),
        &params,
        &NoProgress,
    )
    .unwrap();
    let lattice = ic.lattice().expect("the ICs are a displaced lattice");
    assert!(lattice.looks_like_displaced_lattice());
    let index = IdIndex::new(&ic.ids).unwrap();
    // The displacement field on the lattice, S = x − q (minimum image), for the top-hat method.
    let n_side = lattice.convention.n_side as usize;
    let mut disp = vec![[0.0; 3]; ic.ids.len()];
    for (p, &id) in ic.ids.iter().enumerate() {
        let g = lattice.convention.grid_index(id).unwrap();
        let site = ((g[0] as usize) * n_side + g[1] as usize) * n_side + g[2] as usize;
        let q = lattice.lagrangian_position(id, l);
        disp[site] = [0, 1, 2].map(|d| min_image(ic.pos[p][d] - q[d], l));
    }
    let field = DisplacementField::new(&disp, n_side, l);
    let refs = reference();
    assert_eq!(refs.len(), cat.haloes.len());
    let (mut ratios, mut angles): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    let (mut ratios_ext, mut angles_ext): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    let (mut ratios_th, mut angles_th): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    let (mut ratios_th3, mut angles_th3): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    for r in &refs {
        let h = cat
            .haloes
            .iter()
            .filter(|h| h.n_fof == r.n_fof)
            .min_by(|a, b| {
                rel_diff(&a.angular_momentum, &r.l_z0)
                    .total_cmp(&rel_diff(&b.angular_momentum, &r.l_z0))
            })
            .unwrap();
        let at_ic = index.indices_of(&h.members, "the IC snapshot").unwrap();
        let mass: Vec<f64> = at_ic.iter().map(|&i| ic.particle_mass(i)).collect();
        let q: Vec<[f64; 3]> = h
            .members
            .iter()
            .map(|&id| lattice.lagrangian_position(id, l))
            .collect();
        let proto = ProtoHalo::new(&q, &mass, l);
        for d in 0..3 {
            assert!(
                (proto.q_bar[d] - r.q_bar[d]).abs() < 1e-9,
                "q̄ {:?} vs {:?}",
                proto.q_bar,
                r.q_bar
            );
        }
        let pos: Vec<[f64; 3]> = at_ic.iter().map(|&i| ic.pos[i]).collect();
        let vel: Vec<[f64; 3]> = at_ic.iter().map(|&i| ic.vel[i]).collect();
        let l_ic = true_spin(&pos, &vel, &mass, ic.scale_factor, l);
        assert!(
            rel_diff(&l_ic, &r.l_ic) < 1e-5,
            "L(z=50) {l_ic:?} vs {:?}",
            r.l_ic
        );

        // Fit-total: the symmetric 𝒟 of the IC velocities against the IC positions x′ (eq. 13;
        // fitting against q′ instead misses the reference by 5 %), then L = a ε_ijk 𝒟_kl I_lj
        // with the Lagrangian inertia.
        let (_, x_rel) = centred(&pos, &mass, l);
        let v_mean = mass_weighted_mean(&vel, &mass);
        let v_rel: Vec<[f64; 3]> = vel
            .iter()
            .map(|v| [0, 1, 2].map(|d| v[d] - v_mean[d]))
            .collect();
        let fit = fit_symmetric_deformation(&x_rel, &v_rel, &mass).unwrap();
        let l_fit = spin_second_order(ic.scale_factor, &fit, &proto.inertia);
        assert!(
            rel_diff(&l_fit, &r.l_fit) < 1e-5,
            "n_fof {}: Lm2 {l_fit:?} vs {:?}",
            r.n_fof,
            r.l_fit
        );
        // Fit-external: remove the velocity induced by the proto-halo's own gravity at x minus
        // the same particles' attraction at q (the paper's recipe), then fit again.
        let cosmo = Cosmology::einstein_de_sitter(0.5);
        let a = ic.scale_factor;
        let per_g = 2.0 * cosmo.growth_rate(a) / (3.0 * cosmo.omega_m_at(a) * cosmo.hubble(a));
        let v_x = self_gravity_velocity(&x_rel, &mass, a, 0.011, per_g);
        let v_q = self_gravity_velocity(&proto.q_rel, &mass, a, 0.011, per_g);
        let v_ext: Vec<[f64; 3]> = v_rel
            .iter()
            .zip(v_x.iter().zip(&v_q))
            .map(|(v, (sx, sq))| [0, 1, 2].map(|d| v[d] - (sx[d] - sq[d])))
            .collect();
        let fit_ext = fit_symmetric_deformation(&x_rel, &v_ext, &mass).unwrap();
        let l_ext = spin_second_order(a, &fit_ext, &proto.inertia);
        assert!(
            rel_diff(&l_ext, &r.l_ext) < 1e-9,
            "n_fof {}: Lm3 {l_ext:?} vs {:?}",
            r.n_fof,
            r.l_ext
        );
        // Top-hat: the smoothed displacement gradient at q̄ times a H f, at the radius that holds
        // the bound mass at the mean density.
        let radius = l
            * (3.0 * h.n_bound as f64 / (4.0 * std::f64::consts::PI * ic.ids.len() as f64)).cbrt();
        let smoothed = field.smoothed_at(&proto.q_bar, radius);
        let vel_per_disp = a * cosmo.hubble(a) * cosmo.growth_rate(a);
        let d_tophat = smoothed.gradient.map(|row| row.map(|v| vel_per_disp * v));
        let d3_tophat = smoothed
            .hessian
            .map(|m| m.map(|row| row.map(|v| vel_per_disp * v)));
        let l1 = spin_second_order(a, &d_tophat, &proto.inertia);
        let l3 = spin_third_order(a, &d3_tophat, &proto.third_moment);
        assert!(
            rel_diff(&l1, &r.l_tophat) < 1e-6,
            "n_fof {}: Lm1 {l1:?} vs {:?}",
            r.n_fof,
            r.l_tophat
        );
        assert!(
            rel_diff(&l3, &r.l_tophat_3rd) < 1e-6,
            "n_fof {}: Lm1_3rd {l3:?} vs {:?}",
            r.n_fof,
            r.l_tophat_3rd
        );
        // δ0 = −tr ∂S/∂q and λ1 = the largest eigenvalue of −∂S/∂q, extrapolated with D = a.
        let growth = cosmo.growth(a);
        let trace = smoothed.gradient[0][0] + smoothed.gradient[1][1] + smoothed.gradient[2][2];
        let minus = smoothed.gradient.map(|row| row.map(|v| -v));
        let delta0 = -trace / growth;
        let lambda1 = symmetric_eigenvalues(&minus)[0] / growth;
        assert!(
            (delta0 - r.delta0).abs() < 1e-6 * r.delta0.abs(),
            "δ0 {delta0} vs {}",
            r.delta0
        );
        assert!(
            (lambda1 - r.lambda1).abs() < 1e-6 * r.lambda1.abs(),
            "λ1 {lambda1} vs {}",
            r.lambda1
        );
        let l13 = [l1[0] + l3[0], l1[1] + l3[1], l1[2] + l3[2]];
        ratios_th.push(norm_ratio(&l1, &l_ic));
        angles_th.push(angle_deg(&l1, &l_ic));
        ratios_th3.push(norm_ratio(&l13, &l_ic));
        angles_th3.push(angle_deg(&l13, &l_ic));
        ratios.push(norm_ratio(&l_fit, &l_ic));
        angles.push(angle_deg(&l_fit, &l_ic));
        ratios_ext.push(norm_ratio(&l_ext, &l_ic));
        angles_ext.push(angle_deg(&l_ext, &l_ic));
    }
    // Table rows TTT/NB at z = 50 for every method: the reference's summary.json.
    let text = std::fs::read_to_string(format!("{FIXTURE}reference/unbound/summary.json")).unwrap();
    let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (table, method, values) in [
        ("amplitude", "fit_total", &ratios),
        ("angle_deg", "fit_total", &angles),
        ("amplitude", "fit_external", &ratios_ext),
        ("amplitude", "tophat", &ratios_th),
        ("angle_deg", "tophat", &angles_th),
        ("amplitude", "tophat+3rd", &ratios_th3),
        ("angle_deg", "tophat+3rd", &angles_th3),
        ("angle_deg", "fit_external", &angles_ext),
    ] {
        let row = summary[table]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["comparison"] == "TTT/NB" && r["method"] == method && r["z"] == 50.0)
            .unwrap();
        let ours = serde_json::to_value(summarize(values).unwrap()).unwrap();
        assert_eq!(ours["n"], row["n"]);
        for key in ["mean", "p2_5", "p15_9", "p50", "p84_1", "p97_5", "scatter"] {
            let (a, b) = (ours[key].as_f64().unwrap(), row[key].as_f64().unwrap());
            assert!(
                (a - b).abs() < 1e-5 * b.abs(),
                "{table} {method} {key}: {a} vs {b}"
            );
        }
    }
}
