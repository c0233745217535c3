//! Rockstar's own binary output on the fixture's z = 0 snapshot, read halo by halo against the
//! ASCII catalogue Rockstar wrote beside it and against the snapshot's particles.

use std::collections::{HashMap, HashSet};

use ttt_core::halo::catalogue::{CatalogueObjects, member_groups};
use ttt_core::periodic::separation;
use ttt_core::snapshot::rockstar::{self, RockstarChunk};
use ttt_core::snapshot::rockstar_ascii;

use crate::common::{FIXTURE, snapshot};

fn chunk() -> RockstarChunk {
    let bytes = std::fs::read(format!("{FIXTURE}rockstar/halos_005.0.bin")).unwrap();
    rockstar::read_chunk(&mut &bytes[..], bytes.len() as u64).unwrap()
}

/// The ASCII catalogue's rows: id num_p mvir mbound_vir rvir vmax rvmax vrms x y z vx vy vz ….
fn ascii_rows() -> Vec<Vec<f64>> {
    std::fs::read_to_string(format!("{FIXTURE}rockstar/halos_005.0.ascii"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// Equal to the ASCII file's printed digits: `rel` relative, or `abs` absolute.
fn close(a: f64, b: f64, rel: f64, abs: f64) -> bool {
    (a - b).abs() <= abs.max(rel * b.abs())
}

#[test]
fn the_binary_header_is_the_runs() {
    let h = chunk().header;
    assert_eq!((h.snap, h.chunk), (0, 0));
    assert_eq!(h.version, "0.99.9-RC3");
    assert_eq!(
        (h.scale_factor, h.omega_m, h.omega_lambda, h.h),
        (1.0, 1.0, 0.0, 0.5)
    );
    assert_eq!((h.num_halos, h.num_particles), (113, 12_367));
    assert!(close(h.box_size, 10.568_75, 1e-6, 0.0), "{}", h.box_size);
    assert!(
        close(h.particle_mass, 9.996_43e9, 1e-5, 0.0),
        "{}",
        h.particle_mass
    );
}

#[test]
fn every_halo_is_the_one_the_ascii_catalogue_lists() {
    let chunk = chunk();
    let rows = ascii_rows();
    assert_eq!(rows.len(), chunk.halos.len());
    for (h, row) in chunk.halos.iter().zip(&rows) {
        let id = h.id;
        assert_eq!(id as f64, row[0]);
        assert_eq!(h.num_p as f64, row[1], "halo {id}: num_p");
        assert!(
            close(h.mass, row[2], 1e-3, 0.0),
            "halo {id}: mvir {} vs {}",
            h.mass,
            row[2]
        );
        assert!(close(h.bound_mass, row[3], 1e-3, 0.0), "halo {id}: mbound");
        assert!(close(h.radius_kpc, row[4], 1e-6, 1e-5), "halo {id}: rvir");
        assert!(close(h.vmax, row[5], 1e-6, 1e-5), "halo {id}: vmax");
        for k in 0..3 {
            assert!(
                close(h.pos[k], row[8 + k], 0.0, 1e-6),
                "halo {id}: pos[{k}]"
            );
            assert!(
                close(h.vel[k], row[11 + k], 1e-6, 1e-5),
                "halo {id}: vel[{k}]"
            );
        }
    }
}

#[test]
fn every_member_is_a_particle_of_the_snapshot_near_its_halo() {
    let chunk = chunk();
    let snap = snapshot("snapshot_005");
    let index: HashMap<u64, usize> = snap
        .ids
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i))
        .collect();
    // No particle is listed twice.
    let distinct: HashSet<u64> = chunk.ids.iter().copied().collect();
    assert_eq!(distinct.len(), chunk.ids.len());
    let l = snap.box_mpc_h;
    for (i, h) in chunk.halos.iter().enumerate() {
        let members = chunk.members(i);
        assert_eq!(members.len() as u64, h.num_p);
        assert!(
            members.len() >= 10,
            "halo {}: {} members",
            h.id,
            members.len()
        );
        let mut offset = [0.0; 3];
        for id in members {
            let p = index[id];
            let d = separation(&snap.pos[p], &h.pos, l);
            for k in 0..3 {
                offset[k] += d[k] / members.len() as f64;
            }
        }
        let cm_off = offset.iter().map(|d| d * d).sum::<f64>().sqrt();
        // Rockstar's position is its core's, but the members' centre of mass lies within rvir
        // (a member list shifted onto another halo's particles would not).
        assert!(
            cm_off < h.radius_kpc * 1e-3,
            "halo {}: members' centre {cm_off} Mpc/h from it, rvir {} kpc/h",
            h.id,
            h.radius_kpc
        );
    }
}

#[test]
fn hosts_take_their_subhaloes_members_and_subhaloes_their_own() {
    let chunk = chunk();
    let cat = rockstar::to_catalogue(std::slice::from_ref(&chunk)).unwrap();
    let parents = rockstar::parents(&chunk.halos, chunk.header.box_size);
    // The parents by brute force, as Rockstar's find_parents defines them.
    let l = chunk.header.box_size;
    let mut order: Vec<usize> = (0..chunk.halos.len()).collect();
    order.sort_by(|&a, &b| chunk.halos[b].vmax.total_cmp(&chunk.halos[a].vmax));
    let mut brute = vec![None; chunk.halos.len()];
    for &i in &order {
        let h1 = &chunk.halos[i];
        let r = (h1.radius_kpc * 1e-3).min(l / 2.01);
        for (j, h2) in chunk.halos.iter().enumerate() {
            let d = separation(&h2.pos, &h1.pos, l);
            if h2.radius_kpc < h1.radius_kpc && d.iter().map(|x| x * x).sum::<f64>() < r * r {
                brute[j] = Some(i);
            }
        }
    }
    assert_eq!(parents, brute);
    let n_subs = parents.iter().filter(|p| p.is_some()).count();
    assert_eq!((cat.groups.len(), cat.subhaloes.len()), (106, 7));
    assert_eq!(n_subs, 7);
    let m = cat.member_ids.as_ref().unwrap();
    // Every listed particle is in exactly one group, and in a subhalo only if it is one's.
    let in_groups: usize = m.groups.iter().map(|r| r.end - r.start).sum();
    assert_eq!(in_groups, chunk.ids.len());
    let in_subs: usize = m.subhaloes.iter().map(|r| r.end - r.start).sum();
    let subs_own: u64 = chunk
        .halos
        .iter()
        .zip(&parents)
        .filter(|(_, p)| p.is_some())
        .map(|(h, _)| h.num_p)
        .sum();
    assert_eq!(in_subs as u64, subs_own);

    // Through the analysis' own route: every member found in the snapshot, each group's
    // centre of mass near its host.
    let snap = snapshot("snapshot_005");
    for which in [CatalogueObjects::Groups, CatalogueObjects::Subhaloes] {
        let got = member_groups(&cat, which, &snap, 1e-3, 10).unwrap();
        let expected = match which {
            CatalogueObjects::Groups => &m.groups,
            CatalogueObjects::Subhaloes => &m.subhaloes,
        };
        assert_eq!(got.numbers.len(), expected.len());
        for (k, &g) in got.numbers.iter().enumerate() {
            assert_eq!(
                got.groups.group(k).len(),
                expected[g].end - expected[g].start
            );
        }
    }
}

#[test]
fn a_rockstar_catalogue_of_another_output_is_refused() {
    let cat = rockstar::to_catalogue(&[chunk()]).unwrap();
    let early = snapshot("snapshot_004");
    let e = member_groups(&cat, CatalogueObjects::Groups, &early, 1e-3, 10).unwrap_err();
    assert!(e.to_string().contains("same output"), "{e}");
    // The same time but particles that moved (the z = 0.2 positions with the z = 0 header):
    // the members' centres are not where the catalogue puts the haloes.
    let z0 = snapshot("snapshot_005");
    let moved = ttt_core::snapshot::Snapshot {
        scale_factor: z0.scale_factor,
        redshift: z0.redshift,
        ..early
    };
    let e = member_groups(&cat, CatalogueObjects::Groups, &moved, 1e-3, 10).unwrap_err();
    assert!(e.to_string().contains("not the output"), "{e}");
}

#[test]
fn the_text_catalogue_is_described_as_the_binary_header_and_its_own_rows_say() {
    let text = std::fs::read(format!("{FIXTURE}rockstar/halos_005.0.ascii")).unwrap();
    assert!(rockstar_ascii::is_rockstar_ascii(&text));
    let cat = rockstar_ascii::read_ascii(&text[..]).unwrap();
    let h = chunk().header;
    assert_eq!(cat.kind, rockstar_ascii::AsciiKind::HalosAscii);
    assert_eq!(cat.version.as_deref(), Some(h.version.as_str()));
    assert_eq!(cat.scale_factor, h.scale_factor);
    assert_eq!(cat.cosmology, Some([h.omega_m, h.omega_lambda, h.h]));
    // The text prints six decimals of what the binary holds as a float.
    assert!(close(cat.box_size, h.box_size, 0.0, 1e-6), "{cat:?}");
    assert!(close(
        cat.particle_mass.unwrap(),
        h.particle_mass,
        1e-5,
        0.0
    ));
    let rows = ascii_rows();
    let mut counts: Vec<u64> = rows.iter().map(|r| r[1] as u64).collect();
    counts.sort_unstable_by(|a, b| b.cmp(a));
    assert_eq!(cat.n_halos, rows.len() as u64);
    assert_eq!(cat.n_halos, chunk().halos.len() as u64);
    assert_eq!(cat.largest, counts[..5]);
}
