//! AHF's ASCII pair written (per AHF 1.0's `WriteHalosLegacy` and `WriteParticlesLegacy`) with
//! the membership Rockstar found on the fixture's z = 0 snapshot: read back, its hosts and
//! subhaloes are Rockstar's, particle for particle; a catalogue of another output or of other
//! particles is refused.

use ttt_core::halo::catalogue::{CatalogueObjects, member_groups};
use ttt_core::snapshot::{ahf, rockstar};

use crate::common::{FIXTURE, snapshot};

fn chunk() -> rockstar::RockstarChunk {
    let bytes = std::fs::read(format!("{FIXTURE}rockstar/halos_005.0.bin")).unwrap();
    rockstar::read_chunk(&mut &bytes[..], bytes.len() as u64).unwrap()
}

/// The `.AHF_halos` and `.AHF_particles` text AHF would write for Rockstar's haloes: hosts by
/// Rockstar's parents, each halo's list its own members and those of every halo below it (AHF
/// lists a host's subhaloes' particles as its own), positions and radii in kpc/h.
pub fn ahf_files(chunk: &rockstar::RockstarChunk) -> (String, String) {
    let parent = rockstar::parents(&chunk.halos, chunk.header.box_size);
    let n = chunk.halos.len();
    let mut lists: Vec<Vec<u64>> = (0..n).map(|i| chunk.members(i).to_vec()).collect();
    for i in 0..n {
        let mut at = parent[i];
        while let Some(p) = at {
            let own = chunk.members(i).to_vec();
            lists[p].extend(own);
            at = parent[p];
        }
    }
    let mut halos = String::from(
        "#ID(1)\thostHalo(2)\tnumSubStruct(3)\tMhalo(4)\tnpart(5)\tXc(6)\tYc(7)\tZc(8)\tVXc(9)\t\
         VYc(10)\tVZc(11)\tRhalo(12)\tRmax(13)\n",
    );
    let mut particles = format!("{n:15}\n");
    for (i, h) in chunk.halos.iter().enumerate() {
        let subs = parent.iter().filter(|p| **p == Some(i)).count();
        let host = parent[i].map_or(-1, |p| p as i64);
        let [x, y, z] = h.pos.map(|v| v * 1000.0);
        halos.push_str(&format!(
            "{i}\t{host}\t{subs}\t{:.6e}\t{}\t{x:.8}\t{y:.8}\t{z:.8}\t0.0\t0.0\t0.0\t{:.2}\t0.0\n",
            h.mass,
            lists[i].len(),
            h.radius_kpc
        ));
        particles.push_str(&format!("{} {i}\n", lists[i].len()));
        for id in &lists[i] {
            particles.push_str(&format!("{id}\t1\n"));
        }
    }
    (halos, particles)
}

#[test]
fn ahfs_haloes_of_rockstars_membership_are_rockstars() {
    let chunk = chunk();
    let (halos_text, particles_text) = ahf_files(&chunk);
    let halos = ahf::read_halos(halos_text.as_bytes()).unwrap();
    let particles = ahf::read_particles(particles_text.as_bytes()).unwrap();
    let cat = ahf::to_catalogue(&halos, &particles, Some(0.0)).unwrap();
    let reference = rockstar::to_catalogue(std::slice::from_ref(&chunk)).unwrap();
    assert_eq!((cat.groups.len(), cat.subhaloes.len()), (106, 7));
    let snap = snapshot("snapshot_005");
    for which in [CatalogueObjects::Groups, CatalogueObjects::Subhaloes] {
        let got = member_groups(&cat, which, &snap, 1e-3, 10).unwrap();
        let expected = member_groups(&reference, which, &snap, 1e-3, 10).unwrap();
        assert_eq!(got, expected, "{which:?}");
    }
    // Without the redshift (no name) the pairing rests on the members: the same haloes.
    let unnamed = ahf::to_catalogue(&halos, &particles, None).unwrap();
    let got = member_groups(&unnamed, CatalogueObjects::Groups, &snap, 1e-3, 10).unwrap();
    assert_eq!(got.numbers.len(), 106);
}

#[test]
fn an_ahf_catalogue_of_another_output_or_other_particles_is_refused() {
    let (halos_text, particles_text) = ahf_files(&chunk());
    let halos = ahf::read_halos(halos_text.as_bytes()).unwrap();
    let particles = ahf::read_particles(particles_text.as_bytes()).unwrap();
    let early = snapshot("snapshot_004");
    // Named for z = 0, paired with the z = 0.2 snapshot: refused by the time.
    let named = ahf::to_catalogue(&halos, &particles, Some(0.0)).unwrap();
    let e = member_groups(&named, CatalogueObjects::Groups, &early, 1e-3, 10).unwrap_err();
    assert!(e.to_string().contains("same output"), "{e}");
    // Without a time, by where the members are.
    let unnamed = ahf::to_catalogue(&halos, &particles, None).unwrap();
    let e = member_groups(&unnamed, CatalogueObjects::Groups, &early, 1e-3, 10).unwrap_err();
    assert!(e.to_string().contains("not the output"), "{e}");
    // An ID that is no particle of the snapshot.
    let foreign = particles_text.replacen("\t1\n", "\t1\n99999999\t1\n", 1);
    let foreign = foreign.replacen(
        &format!("{} 0\n", halos[0].npart),
        &format!("{} 0\n", halos[0].npart + 1),
        1,
    );
    let halos_plus = halos_text.replacen(
        &format!("\t{}\t", halos[0].npart),
        &format!("\t{}\t", halos[0].npart + 1),
        1,
    );
    let cat = ahf::to_catalogue(
        &ahf::read_halos(halos_plus.as_bytes()).unwrap(),
        &ahf::read_particles(foreign.as_bytes()).unwrap(),
        Some(0.0),
    )
    .unwrap();
    let z0 = snapshot("snapshot_005");
    let e = member_groups(&cat, CatalogueObjects::Groups, &z0, 1e-3, 10).unwrap_err();
    assert!(e.to_string().contains("99999999 is not a particle"), "{e}");
}
