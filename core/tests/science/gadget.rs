//! Gadget snapshot I/O: the real GADGET-4 fixture, round trips through every layout, multi-file
//! sets, and robustness against truncated and corrupted input.

use std::collections::HashMap;
use std::io::Cursor;

use proptest::prelude::*;
use ttt_core::snapshot::gadget::{self, TAIL_BYTES};
use ttt_core::snapshot::lattice::LatticeOrder;
use ttt_core::snapshot::{
    Endian, Format, GadgetFile, Header, Layout, ParticleMass, Snapshot, SnapshotError,
    SnapshotUnits,
};

use crate::common::FIXTURE;

/// Redshifts of format1/snapshot_000 … 005 as the fixture README gives them.
const REDSHIFTS: [f64; 6] = [50.0, 3.01470, 1.20554, 0.59750, 0.20238, 0.0];

const N32: u32 = 32 * 32 * 32;

fn fixture_bytes(rel: &str) -> Vec<u8> {
    std::fs::read(format!("{FIXTURE}{rel}")).unwrap_or_else(|e| panic!("reading {rel}: {e}"))
}

fn read(bytes: &[u8]) -> Result<(GadgetFile, Layout), SnapshotError> {
    gadget::read_file(&mut Cursor::new(bytes))
}

fn fixture(rel: &str) -> (GadgetFile, Layout) {
    read(&fixture_bytes(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn write(file: &GadgetFile, layout: Layout) -> Vec<u8> {
    let mut out = Vec::new();
    gadget::write_file(&mut out, file, layout).expect("write");
    out
}

fn by_id(f: &GadgetFile) -> HashMap<u64, ([f64; 3], [f64; 3])> {
    f.ids
        .iter()
        .zip(f.pos.iter().zip(&f.vel))
        .map(|(&id, (&p, &v))| (id, (p, v)))
        .collect()
}

/// Deterministic pseudo-random numbers (splitmix64), so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }

    /// A value exactly representable in f32, so that single-precision round trips are exact.
    fn f32_value(&mut self, scale: f64) -> f64 {
        f64::from(((self.next() >> 11) as f64 / (1u64 << 53) as f64 * scale) as f32)
    }
}

/// A small synthetic file with several types; `mass_block` puts types 0 and 3 in the MASS block.
fn sample(mass_block: bool, seed: u64) -> GadgetFile {
    let mut rng = Rng(seed);
    let npart = [3, 5, 0, 2, 0, 4];
    let mass = if mass_block {
        [0.0, 0.5, 0.0, 0.0, 0.0, 2.0]
    } else {
        [1.0, 0.5, 0.0, 0.25, 0.0, 2.0]
    };
    let n: usize = npart.iter().sum::<u32>() as usize;
    let mut tail: Vec<u8> = (0..TAIL_BYTES).map(|_| rng.next() as u8).collect();
    // Header bytes 168–191 are the high words of the totals: in `npart_total`, zero in the tail.
    tail[8..32].fill(0);
    let header = Header {
        npart,
        mass,
        time: 0.25,
        redshift: 3.0,
        flag_sfr: 1,
        flag_feedback: -2,
        npart_total: npart.map(u64::from),
        flag_cooling: 3,
        num_files: 1,
        box_size: 1000.0,
        omega0: 0.3,
        omega_lambda: 0.7,
        hubble_param: 0.7,
        tail,
    };
    let n_mass = header.n_in_mass_block() as usize;
    GadgetFile {
        header,
        pos: (0..n)
            .map(|_| [0; 3].map(|_| rng.f32_value(1000.0)))
            .collect(),
        vel: (0..n)
            .map(|_| [0; 3].map(|_| f64::from((rng.f32_value(600.0) - 300.0) as f32)))
            .collect(),
        ids: (0..n as u64).map(|i| 1000 + 3 * i).collect(),
        masses: (0..n_mass).map(|_| rng.f32_value(10.0)).collect(),
    }
}

fn all_layouts() -> Vec<Layout> {
    let mut v = Vec::new();
    for format in [Format::One, Format::Two] {
        for endian in [Endian::Little, Endian::Big] {
            for float_bytes in [4, 8] {
                for id_bytes in [4, 8] {
                    v.push(Layout {
                        format,
                        endian,
                        float_bytes,
                        id_bytes,
                    });
                }
            }
        }
    }
    v
}

/// Offsets of every record marker boundary (start of each record and the end of the file).
fn record_boundaries(bytes: &[u8], endian: Endian) -> Vec<usize> {
    let mut out = Vec::new();
    let mut o = 0;
    while o + 4 <= bytes.len() {
        out.push(o);
        let m: [u8; 4] = bytes[o..o + 4].try_into().expect("4 bytes");
        let m = match endian {
            Endian::Little => u32::from_le_bytes(m),
            Endian::Big => u32::from_be_bytes(m),
        } as usize;
        o += m + 8;
    }
    out.push(bytes.len());
    out
}

// ---------------------------------------------------------------------------------------------
// The real GADGET-4 fixture.

#[test]
fn fixture_format1_headers_match_readme() {
    for (i, z) in REDSHIFTS.iter().enumerate() {
        let rel = format!("format1/snapshot_00{i}");
        let bytes = fixture_bytes(&rel);
        let (h, layout) = gadget::read_header(&mut Cursor::new(&bytes)).expect("header");
        assert_eq!(
            layout,
            Layout {
                format: Format::One,
                endian: Endian::Little,
                float_bytes: 4,
                id_bytes: 4
            },
            "{rel}"
        );
        assert_eq!(h.npart, [0, N32, 0, 0, 0, 0], "{rel}");
        assert_eq!(h.npart_total, [0, u64::from(N32), 0, 0, 0, 0], "{rel}");
        assert!(
            (h.mass[1] - 0.99964309).abs() < 1e-8,
            "{rel}: {}",
            h.mass[1]
        );
        assert_eq!(h.mass.iter().filter(|&&m| m != 0.0).count(), 1);
        assert_eq!(h.box_size, 10568.75, "{rel}");
        assert_eq!((h.omega0, h.omega_lambda, h.hubble_param), (1.0, 0.0, 0.5));
        assert_eq!(h.num_files, 1);
        assert!((h.redshift - z).abs() < 1e-4, "{rel}: z = {}", h.redshift);
        assert!((h.time - 1.0 / (1.0 + h.redshift)).abs() < 1e-9, "{rel}");
        // GADGET-4's header quirks (see the fixture README): a double 0.1 at bytes 160–167 and
        // the totals again as int64 at bytes 208–255.
        assert_eq!(h.tail.len(), TAIL_BYTES);
        assert_eq!(f64::from_le_bytes(h.tail[0..8].try_into().unwrap()), 0.1);
        let t64: Vec<u64> = h.tail[48..96]
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(t64, h.npart_total.to_vec());
        let (f, _) = read(&bytes).expect("file");
        assert_eq!(f.header, h, "read_header and read_file agree");
        assert!(f.masses.is_empty());
    }
}

#[test]
fn fixture_ids_are_exactly_one_to_n() {
    for i in 0..6 {
        let (f, _) = fixture(&format!("format1/snapshot_00{i}"));
        let mut ids = f.ids.clone();
        ids.sort_unstable();
        assert!(ids.iter().copied().eq(1..=u64::from(N32)), "snapshot_00{i}");
    }
}

#[test]
fn fixture_format2_matches_format1() {
    for i in [0, 5] {
        let (f1, l1) = fixture(&format!("format1/snapshot_00{i}"));
        let (f2, l2) = fixture(&format!("format2/snapshot_00{i}"));
        assert_eq!(l2.format, Format::Two);
        assert_eq!(
            (l2.endian, l2.float_bytes, l2.id_bytes),
            (l1.endian, l1.float_bytes, l1.id_bytes)
        );
        assert_eq!(f1.header, f2.header);
        let (a, b) = (by_id(&f1), by_id(&f2));
        assert_eq!(a.len(), N32 as usize);
        assert_eq!(a, b, "snapshot_00{i}: particle data by ID");
    }
}

#[test]
fn fixture_lattice_detection() {
    let units = SnapshotUnits::default();
    let (ic, _) = fixture("format1/snapshot_000");
    let ic = Snapshot::from_gadget(ic, &units, 1).expect("snapshot");
    let c = ic.lattice().expect("IC IDs form a lattice");
    assert_eq!(c.convention.n_side, 32);
    assert_eq!(c.convention.id_offset, 1);
    assert_eq!(c.convention.order, LatticeOrder::XSlowest);
    assert!(!c.convention.half_cell);
    assert!(c.looks_like_displaced_lattice(), "{c:?}");
    assert!(c.rms_displacement_over_spacing < 0.5, "{c:?}");
    // The README's convention: ID − 1 = (ix·32 + iy)·32 + iz, q = i·L/32.
    let l = ic.box_mpc_h;
    let q = c.lagrangian_position(1 + (3 * 32 + 4) * 32 + 5, l);
    for (qc, i) in q.iter().zip([3.0, 4.0, 5.0]) {
        assert!((qc - i * l / 32.0).abs() < 1e-12);
    }

    let (z0, _) = fixture("format1/snapshot_005");
    let z0 = Snapshot::from_gadget(z0, &units, 1).expect("snapshot");
    let c0 = z0.lattice().expect("IDs are still a lattice at z = 0");
    assert!(!c0.looks_like_displaced_lattice(), "{c0:?}");
    assert!(c0.rms_displacement_over_spacing > c.rms_displacement_over_spacing);
}

#[test]
fn fixture_converts_to_internal_units() {
    let units = SnapshotUnits::default();
    let (f, _) = fixture("format1/snapshot_002");
    let raw = f.clone();
    let s = Snapshot::from_gadget(f, &units, 1).expect("snapshot");
    assert!((s.box_mpc_h - 10.56875).abs() < 1e-12);
    assert!((s.redshift - 1.20554).abs() < 1e-4);
    assert_eq!((s.omega_m, s.omega_lambda, s.h), (1.0, 0.0, 0.5));
    assert_eq!(s.n_particles(), N32 as usize);
    match s.mass {
        ParticleMass::Uniform(m) => assert!((m / 0.99964309e10 - 1.0).abs() < 1e-8, "{m}"),
        ParticleMass::PerParticle(_) => panic!("the fixture has a mass table"),
    }
    assert_eq!(s.particle_mass(17), s.particle_mass(0));
    assert!((s.total_mass() / (f64::from(N32) * 0.99964309e10) - 1.0).abs() < 1e-8);
    let sqrt_a = s.scale_factor.sqrt();
    for i in 0..s.n_particles() {
        for c in 0..3 {
            assert!((0.0..s.box_mpc_h).contains(&s.pos[i][c]));
            let x = raw.pos[i][c] * 1e-3;
            let d = (s.pos[i][c] - x).abs();
            assert!(d < 1e-9 || (d - s.box_mpc_h).abs() < 1e-9, "wrapping only");
            assert_eq!(s.vel[i][c], raw.vel[i][c] * sqrt_a);
        }
    }
    assert_eq!(s.ids, raw.ids);
    assert!(matches!(
        Snapshot::from_gadget(raw.clone(), &units, 0),
        Err(SnapshotError::NoParticles {
            particle_type: 0,
            ..
        })
    ));
    assert!(matches!(
        Snapshot::from_gadget(raw.clone(), &units, 6),
        Err(SnapshotError::Invalid(_))
    ));

    // The inverse gives back the file's numbers up to rounding and wrapping.
    let back = s.to_gadget(&units);
    assert_eq!(back.header.npart, raw.header.npart);
    assert!((back.header.box_size - raw.header.box_size).abs() < 1e-9);
    assert!((back.header.mass[1] / raw.header.mass[1] - 1.0).abs() < 1e-14);
    let again = Snapshot::from_gadget(back, &units, 1).expect("again");
    for i in 0..s.n_particles() {
        for c in 0..3 {
            assert!((again.pos[i][c] - s.pos[i][c]).abs() < 1e-12);
            assert!((again.vel[i][c] - s.vel[i][c]).abs() < 1e-9);
        }
    }
}

#[test]
fn fixture_rewrite_is_byte_identical() {
    let rels = (0..6)
        .map(|i| format!("format1/snapshot_00{i}"))
        .chain([0, 5].map(|i| format!("format2/snapshot_00{i}")));
    for rel in rels {
        let bytes = fixture_bytes(&rel);
        let (f, layout) = read(&bytes).expect("read");
        assert!(write(&f, layout) == bytes, "{rel} rewritten differs");
    }
}

#[test]
fn fixture_fof_catalogue_is_not_a_snapshot() {
    let bytes = fixture_bytes("format1/fof_subhalo_tab_005");
    assert!(matches!(read(&bytes), Err(SnapshotError::NotGadget(_))));
}

// ---------------------------------------------------------------------------------------------
// Round trips.

#[test]
fn round_trip_every_layout() {
    for mass_block in [false, true] {
        let mut f = sample(mass_block, 7);
        for layout in all_layouts() {
            if layout.id_bytes == 8 {
                // IDs beyond 32 bits, and a type whose total needs the high word (so the file
                // is one part of many: a single file holds its totals).
                f.ids[0] = u64::MAX - 1;
                f.ids[1] = 1 << 40;
                f.header.npart_total[5] = 4 + (3 << 32);
                f.header.num_files = 1000;
            } else {
                f = sample(mass_block, 7);
            }
            let bytes = write(&f, layout);
            let (back, detected) = read(&bytes).expect("read back");
            assert_eq!(detected, layout);
            assert_eq!(back, f, "{layout:?}, mass block {mass_block}");
            assert_eq!(
                write(&back, layout),
                bytes,
                "{layout:?}: byte-exact rewrite"
            );
            let (h, l) = gadget::read_header(&mut Cursor::new(&bytes)).expect("header");
            assert_eq!((h, l), (f.header.clone(), layout));
        }
    }
}

#[test]
fn round_trip_empty_and_single_type_files() {
    let mut f = sample(false, 3);
    f.header.npart = [0; 6];
    f.header.npart_total = [0; 6];
    f.pos.clear();
    f.vel.clear();
    f.ids.clear();
    for format in [Format::One, Format::Two] {
        let layout = Layout {
            format,
            endian: Endian::Big,
            float_bytes: 4,
            id_bytes: 4,
        };
        let (back, _) = read(&write(&f, layout)).expect("empty file");
        assert_eq!(back, f);
    }
}

#[test]
fn round_trip_internal_units() {
    let units = SnapshotUnits::default();
    let f = sample(true, 11);
    for t in [0, 3, 5] {
        let s = Snapshot::from_gadget(f.clone(), &units, t).expect("snapshot");
        let back = Snapshot::from_gadget(s.to_gadget(&units), &units, 5.min(s.particle_type))
            .expect("again");
        assert_eq!(back.ids, s.ids);
        assert_eq!(back.mass.clone(), s.mass.clone());
        assert!(matches!(
            (t, &s.mass),
            (0 | 3, ParticleMass::PerParticle(_)) | (5, ParticleMass::Uniform(_))
        ));
        for (a, b) in back.pos.iter().zip(&s.pos) {
            for c in 0..3 {
                assert!((a[c] - b[c]).abs() < 1e-12);
            }
        }
    }
    let peculiar = SnapshotUnits {
        velocity: ttt_core::snapshot::VelocityConvention::Peculiar,
        ..units
    };
    let s = Snapshot::from_gadget(f.clone(), &peculiar, 1).expect("peculiar");
    assert_eq!(s.vel[0], f.vel[3]);
    let bad = SnapshotUnits {
        length_mpc_h: 0.0,
        ..units
    };
    assert!(matches!(
        Snapshot::from_gadget(f, &bad, 1),
        Err(SnapshotError::Invalid(_))
    ));
}

#[test]
fn write_rejects_what_it_cannot_represent() {
    let layout = Layout {
        format: Format::One,
        endian: Endian::Little,
        float_bytes: 4,
        id_bytes: 4,
    };
    let mut f = sample(false, 1);
    f.ids[2] = 1 << 33;
    let mut out = Vec::new();
    assert!(matches!(
        gadget::write_file(&mut out, &f, layout),
        Err(SnapshotError::Invalid(_))
    ));
    let mut f = sample(false, 1);
    f.pos.pop();
    assert!(gadget::write_file(&mut out, &f, layout).is_err());
    let f = sample(false, 1);
    let bad = Layout {
        float_bytes: 2,
        ..layout
    };
    assert!(gadget::write_file(&mut out, &f, bad).is_err());
}

#[test]
fn reads_from_the_current_stream_position() {
    let f = sample(true, 5);
    let layout = all_layouts()[5];
    let mut bytes = b"some prefix".to_vec();
    bytes.extend(write(&f, layout));
    let mut cur = Cursor::new(bytes);
    cur.set_position(11);
    let (back, _) = gadget::read_file(&mut cur).expect("read at offset");
    assert_eq!(back, f);
}

#[test]
fn format2_finds_blocks_by_label() {
    let f = sample(true, 9);
    for endian in [Endian::Little, Endian::Big] {
        let layout = Layout {
            format: Format::Two,
            endian,
            float_bytes: 8,
            id_bytes: 4,
        };
        let bytes = write(&f, layout);
        // Split into whole blocks: a 16-byte label record followed by its data record.
        let cuts = record_boundaries(&bytes, endian);
        let blocks: Vec<&[u8]> = cuts
            .iter()
            .step_by(2)
            .zip(cuts.iter().skip(2).step_by(2))
            .map(|(&a, &b)| &bytes[a..b])
            .collect();
        assert_eq!(blocks.len(), 5, "HEAD POS VEL ID MASS");
        let u32b = |v: u32| match endian {
            Endian::Little => v.to_le_bytes(),
            Endian::Big => v.to_be_bytes(),
        };
        let mut unknown = Vec::new();
        for v in [8, 0, 20, 8, 12] {
            unknown.extend(u32b(v));
        }
        unknown[4..8].copy_from_slice(b"ACCE");
        unknown.extend([7u8; 12]);
        unknown.extend(u32b(12));
        // HEAD first, then the rest shuffled, with an unknown block in between.
        let mut shuffled = blocks[0].to_vec();
        for part in [blocks[4], &unknown[..], blocks[3], blocks[1], blocks[2]] {
            shuffled.extend_from_slice(part);
        }
        let (back, detected) = read(&shuffled).expect("shuffled format 2");
        assert_eq!((back, detected), (f.clone(), layout));

        // The same block twice is corrupt.
        let mut twice = bytes.clone();
        twice.extend_from_slice(blocks[3]);
        let err = read(&twice).expect_err("duplicate");
        assert!(
            matches!(&err, SnapshotError::Corrupt { block, .. } if block == "ID"),
            "{err:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Multi-file sets.

#[test]
fn split_and_combine_round_trip() {
    for mass_block in [false, true] {
        let f = sample(mass_block, 21);
        for k in [1, 2, 3, 7] {
            let parts = gadget::split(&f, k);
            assert_eq!(parts.len(), k);
            let layout = all_layouts()[k % 16];
            // Through bytes, as a multi-file set on disk would go.
            let read_back: Vec<GadgetFile> = parts
                .iter()
                .map(|p| read(&write(p, layout)).expect("part").0)
                .collect();
            assert_eq!(read_back, parts);
            for p in &parts {
                assert_eq!(p.header.num_files, k as i32);
                assert_eq!(p.header.npart_total, f.header.npart_total);
            }
            assert_eq!(gadget::combine(parts).expect("combine"), f, "k = {k}");
        }
    }
}

#[test]
fn combine_rejects_disagreeing_parts() {
    let f = sample(true, 4);
    let inconsistent = |parts: Vec<GadgetFile>, what: &str| match gadget::combine(parts) {
        Err(SnapshotError::Inconsistent(msg)) => {
            assert!(msg.contains(what), "{msg:?} should mention {what}")
        }
        other => panic!("expected Inconsistent about {what}, got {other:?}"),
    };
    let parts = gadget::split(&f, 3);
    let mut p = parts.clone();
    p[1].header.time = 0.5;
    inconsistent(p, "time");
    let mut p = parts.clone();
    p[2].header.box_size = 999.0;
    inconsistent(p, "box_size");
    let mut p = parts.clone();
    p[1].header.omega0 = 0.31;
    inconsistent(p, "omega0");
    let mut p = parts.clone();
    p[0].header.hubble_param = 0.5;
    inconsistent(p, "hubble_param");
    let mut p = parts.clone();
    p[1].header.npart_total[1] += 1;
    inconsistent(p, "npart_total");
    let mut p = parts.clone();
    p.pop();
    inconsistent(p, "num_files");
    let mut p = parts.clone();
    for part in &mut p {
        part.header.npart_total[1] += 1;
    }
    inconsistent(p, "type 1");
    let mut p = parts.clone();
    p[1].header.mass[1] = 0.6;
    inconsistent(p, "mass table");
    inconsistent(Vec::new(), "no parts");
}

// ---------------------------------------------------------------------------------------------
// Robustness.

fn samples_as_bytes() -> Vec<(Vec<u8>, Layout)> {
    all_layouts()
        .into_iter()
        .enumerate()
        .map(|(i, layout)| (write(&sample(i % 2 == 1, i as u64), layout), layout))
        .collect()
}

#[test]
fn truncation_is_always_an_error() {
    let mut rng = Rng(0x5eed);
    for (bytes, layout) in samples_as_bytes() {
        let mut cuts = record_boundaries(&bytes, layout.endian);
        cuts.pop(); // the full length is not a truncation
        cuts.extend((0..200).map(|_| rng.below(bytes.len() as u64) as usize));
        cuts.extend(0..40);
        for cut in cuts {
            let r = read(&bytes[..cut]);
            assert!(
                r.is_err(),
                "{layout:?} cut at {cut} of {} read Ok",
                bytes.len()
            );
            let _ = gadget::read_header(&mut Cursor::new(&bytes[..cut]));
        }
    }
    // The real file at each record boundary, and a few random cuts.
    for rel in ["format1/snapshot_000", "format2/snapshot_000"] {
        let bytes = fixture_bytes(rel);
        let mut cuts = record_boundaries(&bytes, Endian::Little);
        cuts.pop();
        cuts.extend((0..10).map(|_| rng.below(bytes.len() as u64) as usize));
        for cut in cuts {
            assert!(read(&bytes[..cut]).is_err(), "{rel} cut at {cut}");
        }
    }
}

#[test]
fn errors_name_block_and_offset() {
    let bytes = fixture_bytes("format1/snapshot_000");
    // POS record 264..393488, VEL 393488..786712, ID 786712..917792.
    let err = read(&bytes[..500_000]).expect_err("cut in VEL");
    assert!(
        matches!(&err, SnapshotError::Truncated { block, offset: 393_488, .. } if block == "VEL"),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains("VEL") && msg.contains("393488"), "{msg}");

    let err = read(&bytes[..786_714]).expect_err("cut in the ID marker");
    assert!(err.to_string().contains("ID"), "{err}");
    assert!(err.to_string().contains("786712"), "{err}");

    let mut bad = bytes.clone();
    bad[393_484] ^= 1; // trailing POS marker
    let err = read(&bad).expect_err("marker mismatch");
    assert!(
        matches!(&err, SnapshotError::Corrupt { block, offset: 264, .. } if block == "POS"),
        "{err:?}"
    );
    assert!(err.to_string().contains("393484"), "{err}");

    let mut bad = bytes.clone();
    bad[264..268].copy_from_slice(&1000u32.to_le_bytes());
    let err = read(&bad).expect_err("wrong size");
    assert!(err.to_string().contains("POS"), "{err}");
    assert!(err.to_string().contains("393216"), "{err}");

    let mut bad = bytes.clone();
    bad[4 + 128..4 + 136].copy_from_slice(&(-1.0f64).to_le_bytes());
    assert!(matches!(
        read(&bad),
        Err(SnapshotError::InvalidHeader {
            field: "box_size",
            ..
        })
    ));
    let mut bad = bytes.clone();
    bad[4 + 72..4 + 80].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(matches!(
        read(&bad),
        Err(SnapshotError::InvalidHeader { field: "time", .. })
    ));
    let mut bad = bytes.clone();
    bad[4 + 4..4 + 8].copy_from_slice(&(-5i32).to_le_bytes());
    let err = read(&bad).expect_err("negative count");
    assert!(
        matches!(err, SnapshotError::InvalidHeader { field: "npart", .. }),
        "{err:?}"
    );
    let mut bad = bytes.clone();
    bad[4 + 20..4 + 24].copy_from_slice(&100_000_000u32.to_le_bytes());
    let err = read(&bad).expect_err("count beyond file size");
    assert!(
        matches!(err, SnapshotError::InvalidHeader { field: "npart", .. }),
        "{err:?}"
    );

    let bytes2 = fixture_bytes("format2/snapshot_000");
    // HEAD 0..280, POS 280..393520, VEL 393520..786760, ID 786760..917856.
    let err = read(&bytes2[..786_760]).expect_err("no ID block");
    assert!(
        matches!(&err, SnapshotError::MissingBlock { block, offset: 786_760 } if block == "ID"),
        "{err:?}"
    );
    let mut bad = bytes2.clone();
    bad[393_528] ^= 0x40; // the size in VEL's label record
    let err = read(&bad).expect_err("label size");
    assert!(err.to_string().contains("VEL"), "{err}");
}

/// `read_file` and `check_file` refuse `bytes` alike; the message `read_file` gives.
fn refused(bytes: &[u8]) -> String {
    let err = read(bytes).expect_err("refused");
    let checked = gadget::check_file(&mut Cursor::new(bytes)).expect_err("check_file refuses");
    assert_eq!(checked.to_string(), err.to_string());
    err.to_string()
}

#[test]
fn values_that_cannot_be_right_are_refused_naming_the_particle_and_the_field() {
    let bytes = fixture_bytes("format1/snapshot_000");
    let (f, _) = fixture("format1/snapshot_000");
    assert!(gadget::check_file(&mut Cursor::new(&bytes)).is_ok());
    // Header 4..260, POS data from 268, VEL data from 393492 (f32 triples).
    let put_f32 =
        |b: &mut Vec<u8>, at: usize, v: f32| b[at..at + 4].copy_from_slice(&v.to_le_bytes());
    let put_f64 =
        |b: &mut Vec<u8>, at: usize, v: f64| b[at..at + 8].copy_from_slice(&v.to_le_bytes());

    let mut bad = bytes.clone();
    put_f32(&mut bad, 268 + 12 * 12, f32::NAN);
    let err = read(&bad).expect_err("NaN position");
    assert!(
        matches!(&err, SnapshotError::BadParticle { block, index: 12, id: Some(id), .. }
            if block == "POS" && *id == f.ids[12]),
        "{err:?}"
    );
    assert_eq!(
        refused(&bad),
        format!("POS: particle 12 (ID {}): position x is NaN", f.ids[12])
    );

    let mut bad = bytes.clone();
    put_f32(&mut bad, 393_492 + 12 * 7 + 8, f32::INFINITY);
    assert_eq!(
        refused(&bad),
        format!("VEL: particle 7 (ID {}): velocity z is inf", f.ids[7])
    );

    let mut bad = bytes.clone();
    put_f32(&mut bad, 268 + 12 * 3 + 4, 1.5 * 10_568.75);
    assert_eq!(
        refused(&bad),
        format!(
            "POS: particle 3 (ID {}): position y = 15853.125 is outside the box [0, 10568.75] \
             by more than 105.6875",
            f.ids[3]
        )
    );
    // Just outside [0, box), as rounding and lazy wrapping leave positions, is accepted.
    let mut ok = bytes.clone();
    put_f32(&mut ok, 268, -1.0);
    put_f32(&mut ok, 268 + 4, 10_570.0);
    assert_eq!(
        read(&ok).expect("within the tolerance").0.pos[0][..2],
        [-1.0, 10_570.0]
    );

    let mut bad = bytes.clone();
    put_f64(&mut bad, 4 + 72, -1.0);
    assert_eq!(
        refused(&bad),
        "invalid header field time: scale factor -1 is not > 0"
    );
    let mut bad = bytes.clone();
    put_f64(&mut bad, 4 + 80, 2.0);
    assert_eq!(
        refused(&bad),
        format!(
            "invalid header field redshift: 2 with time {}: a(1+z) = {}, not 1",
            f.header.time,
            f.header.time * 3.0
        )
    );
    let mut bad = bytes.clone();
    put_f64(&mut bad, 4 + 24 + 8, -1.0);
    assert_eq!(
        refused(&bad),
        "invalid header field mass: type 1 has mass -1"
    );
    let mut bad = bytes.clone();
    bad[4 + 100..4 + 104].copy_from_slice(&32_767u32.to_le_bytes());
    assert_eq!(
        refused(&bad),
        "invalid header field npart: type 1: the file holds 32768 particles, npart_total says \
         32767 (num_files = 1)"
    );
    assert!(
        gadget::read_header(&mut Cursor::new(&bad)).is_err(),
        "a header check"
    );
}

#[test]
fn bad_values_are_found_in_every_layout_and_in_the_mass_block() {
    for layout in all_layouts() {
        // Types 0 (3 particles) and 3 (2) are in the MASS block; type 3 starts at particle 8.
        let good = sample(true, 9);
        let mut f = good.clone();
        f.pos[4][2] = f64::NAN;
        assert_eq!(
            refused(&write(&f, layout)),
            "POS: particle 4 (ID 1012): position z is NaN",
            "{layout:?}"
        );
        let mut f = good.clone();
        f.vel[13][0] = f64::NEG_INFINITY;
        assert_eq!(
            refused(&write(&f, layout)),
            "VEL: particle 13 (ID 1039): velocity x is -inf",
            "{layout:?}"
        );
        let mut f = good.clone();
        f.masses[3] = -1.0;
        assert_eq!(
            refused(&write(&f, layout)),
            "MASS: particle 8 (ID 1024): mass -1 is not > 0",
            "{layout:?}"
        );
        let mut f = good.clone();
        f.masses[0] = 0.0;
        assert_eq!(
            refused(&write(&f, layout)),
            "MASS: particle 0 (ID 1000): mass 0 is not > 0",
            "{layout:?}"
        );
        let bytes = write(&good, layout);
        assert!(gadget::check_file(&mut Cursor::new(&bytes)).is_ok());
    }
}

#[test]
fn non_gadget_input_is_not_gadget() {
    let inputs: [&[u8]; 5] = [
        b"",
        b"abc",
        b"# this is a text file, not a snapshot\n1 2 3\n",
        &[0u8; 4096],
        &[0xffu8; 300],
    ];
    for input in inputs {
        let err = read(input).expect_err("not gadget");
        assert!(matches!(err, SnapshotError::NotGadget(_)), "{err:?}");
    }
    // A format-2 label record whose first label is not HEAD.
    let mut b = vec![8, 0, 0, 0];
    b.extend(b"POS ");
    b.extend(8u32.to_le_bytes());
    b.extend(8u32.to_le_bytes());
    b.extend(0u32.to_le_bytes());
    b.extend(0u32.to_le_bytes());
    assert!(matches!(read(&b), Err(SnapshotError::NotGadget(_))));
}

#[test]
fn random_byte_flips_never_panic() {
    let mut rng = Rng(42);
    let samples = samples_as_bytes();
    let mut errors = 0;
    for case in 0..800 {
        let (bytes, _) = &samples[case % samples.len()];
        let mut b = bytes.clone();
        for _ in 0..1 + rng.below(4) {
            let i = rng.below(b.len() as u64) as usize;
            b[i] ^= 1 << rng.below(8);
        }
        match read(&b) {
            Ok((f, layout)) => {
                // Whatever was read is a consistent file that writes back as it was read.
                assert_eq!(read(&write(&f, layout)).expect("reread").0, f);
            }
            Err(_) => errors += 1,
        }
        let _ = gadget::read_header(&mut Cursor::new(&b));
    }
    assert!(errors > 0, "some flips hit markers and headers");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn proptest_mutated_files_never_panic(
        which in 0usize..16,
        edits in proptest::collection::vec((any::<u32>(), any::<u8>()), 1..8),
        cut in proptest::option::of(any::<u32>()),
    ) {
        let layout = all_layouts()[which];
        let mut b = write(&sample(which % 3 == 0, which as u64), layout);
        for (pos, val) in edits {
            let i = pos as usize % b.len();
            b[i] = val;
        }
        if let Some(c) = cut {
            b.truncate(c as usize % (b.len() + 1));
        }
        let _ = read(&b);
        let _ = gadget::read_header(&mut Cursor::new(&b));
    }

    #[test]
    fn proptest_arbitrary_bytes_never_panic(b in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = read(&b);
    }

    #[test]
    fn proptest_round_trip(
        counts in proptest::array::uniform6(0u32..6),
        table in proptest::array::uniform6(proptest::bool::ANY),
        which in 0usize..16,
        seed in any::<u64>(),
    ) {
        let mut rng = Rng(seed);
        let layout = all_layouts()[which];
        let mut f = sample(false, seed);
        let n: usize = counts.iter().sum::<u32>() as usize;
        f.header.npart = counts;
        f.header.npart_total = counts.map(u64::from);
        f.header.mass = std::array::from_fn(|t| if table[t] { 0.5 + t as f64 } else { 0.0 });
        let n_mass = f.header.n_in_mass_block() as usize;
        f.pos = (0..n).map(|_| [0; 3].map(|_| rng.f32_value(1000.0))).collect();
        f.vel = (0..n).map(|_| [0; 3].map(|_| rng.f32_value(10.0))).collect();
        f.ids = (0..n).map(|_| rng.below(1 << 32)).collect();
        f.masses = (0..n_mass).map(|_| rng.f32_value(3.0)).collect();
        let (back, detected) = read(&write(&f, layout)).expect("round trip");
        // An all-empty file has no sizes to detect and reads as 4-byte floats and IDs.
        if n > 0 {
            prop_assert_eq!(detected, layout);
        }
        prop_assert_eq!(back, f);
    }
}
