//! The fixture's z = 50 format-1 file with one value made impossible, and the message every
//! reader (`ttt inspect`, an upload, an analysis) refuses it with; the same in HDF5.

// Included by several test files, each using the binary or the HDF5 half.
#![allow(dead_code)]

use std::io::Cursor;

use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{Endian, Format, Layout};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/gadget4-tcdm-32/format1/snapshot_000"
);

/// Header payload from byte 4; POS, VEL and ID data from these bytes (f32 triples, u32 IDs).
const HEAD: usize = 4;
const POS: usize = 268;
const VEL: usize = 393_492;
const ID: usize = 786_716;

/// One impossible file.
pub struct BadFile {
    /// What is wrong, for assertion messages and file names (no spaces).
    pub name: &'static str,
    pub bytes: Vec<u8>,
    /// What the reader says, exactly.
    pub message: String,
}

/// Every kind of impossible value: a NaN position, an infinite velocity, a position outside the
/// box, a negative and a zero mass, a negative time, a redshift that disagrees with the time,
/// and a single file whose count is not its total.
pub fn bad_files() -> Vec<BadFile> {
    let good = std::fs::read(FIXTURE).expect("fixture");
    let id = |i: usize| u32::from_le_bytes(good[ID + 4 * i..ID + 4 * i + 4].try_into().unwrap());
    let time = f64::from_le_bytes(good[HEAD + 72..HEAD + 80].try_into().unwrap());
    let patched = |at: usize, with: &[u8]| {
        let mut b = good.clone();
        b[at..at + with.len()].copy_from_slice(with);
        b
    };
    let mut out = vec![
        BadFile {
            name: "nan_position",
            bytes: patched(POS + 12 * 12, &f32::NAN.to_le_bytes()),
            message: format!("POS: particle 12 (ID {}): position x is NaN", id(12)),
        },
        BadFile {
            name: "infinite_velocity",
            bytes: patched(VEL + 12 * 7 + 8, &f32::INFINITY.to_le_bytes()),
            message: format!("VEL: particle 7 (ID {}): velocity z is inf", id(7)),
        },
        BadFile {
            name: "outside_the_box",
            bytes: patched(POS + 12 * 3 + 4, &(1.5f32 * 10_568.75).to_le_bytes()),
            message: format!(
                "POS: particle 3 (ID {}): position y = 15853.125 is outside the box \
                 [0, 10568.75] by more than 105.6875",
                id(3)
            ),
        },
        BadFile {
            name: "negative_mass",
            bytes: patched(HEAD + 24 + 8, &(-1.0f64).to_le_bytes()),
            message: "invalid header field mass: type 1 has mass -1".to_string(),
        },
        BadFile {
            name: "negative_time",
            bytes: patched(HEAD + 72, &(-1.0f64).to_le_bytes()),
            message: "invalid header field time: scale factor -1 is not > 0".to_string(),
        },
        BadFile {
            name: "inconsistent_redshift",
            bytes: patched(HEAD + 80, &2.0f64.to_le_bytes()),
            message: format!(
                "invalid header field redshift: 2 with time {time}: a(1+z) = {}, not 1",
                time * 3.0
            ),
        },
        BadFile {
            name: "count_not_total",
            bytes: patched(HEAD + 96 + 4, &32_767u32.to_le_bytes()),
            message: "invalid header field npart: type 1: the file holds 32768 particles, \
                      npart_total says 32767 (num_files = 1)"
                .to_string(),
        },
    ];
    // A zero mass needs the MASS block: the same particles with their masses given one by one.
    let (mut f, _) = gadget::read_file(&mut Cursor::new(&good)).expect("fixture");
    let n = f.ids.len();
    f.masses = vec![f.header.mass[1]; n];
    f.masses[5] = 0.0;
    f.header.mass[1] = 0.0;
    let layout = Layout {
        format: Format::One,
        endian: Endian::Little,
        float_bytes: 4,
        id_bytes: 4,
    };
    let mut bytes = Vec::new();
    gadget::write_file(&mut bytes, &f, layout).expect("write");
    out.push(BadFile {
        name: "zero_mass",
        bytes,
        message: format!("MASS: particle 5 (ID {}): mass 0 is not > 0", f.ids[5]),
    });
    out
}

/// The arrays and header values of a GADGET-4-layout HDF5 file of the fixture's z = 50 particles.
struct Hdf5Parts {
    pos: Vec<f32>,
    vel: Vec<f32>,
    ids: Vec<u32>,
    /// Per-particle masses (the mass table then says 0), or the table's.
    masses: Option<Vec<f32>>,
    mass_table: f64,
    time: f64,
    redshift: f64,
    total: u64,
    box_size: f64,
}

fn hdf5_bytes(p: &Hdf5Parts) -> Vec<u8> {
    use hdf5_pure::{AttrValue, FileBuilder};
    let n = p.ids.len() as u64;
    let mut f = FileBuilder::new();
    let mut hg = f.create_group("Header");
    hg.set_attr("BoxSize", AttrValue::F64(p.box_size));
    let table = if p.masses.is_some() {
        0.0
    } else {
        p.mass_table
    };
    hg.set_attr(
        "MassTable",
        AttrValue::F64Array(vec![0.0, table, 0.0, 0.0, 0.0, 0.0]),
    );
    hg.set_attr("NumFilesPerSnapshot", AttrValue::I32(1));
    hg.set_attr(
        "NumPart_ThisFile",
        AttrValue::U32Array(vec![0, n as u32, 0, 0, 0, 0]),
    );
    hg.set_attr(
        "NumPart_Total",
        AttrValue::U64Array(vec![0, p.total, 0, 0, 0, 0]),
    );
    hg.set_attr("Redshift", AttrValue::F64(p.redshift));
    hg.set_attr("Time", AttrValue::F64(p.time));
    f.add_group(hg.finish());
    let mut pg = f.create_group("Parameters");
    pg.set_attr("Omega0", AttrValue::F64(1.0));
    pg.set_attr("OmegaLambda", AttrValue::F64(0.0));
    pg.set_attr("HubbleParam", AttrValue::F64(0.5));
    f.add_group(pg.finish());
    let mut pt = f.create_group("PartType1");
    pt.create_dataset("Coordinates")
        .with_f32_data(&p.pos)
        .with_shape(&[n, 3]);
    pt.create_dataset("Velocities")
        .with_f32_data(&p.vel)
        .with_shape(&[n, 3]);
    pt.create_dataset("ParticleIDs")
        .with_u32_data(&p.ids)
        .with_shape(&[n]);
    if let Some(m) = &p.masses {
        pt.create_dataset("Masses")
            .with_f32_data(m)
            .with_shape(&[n]);
    }
    f.add_group(pt.finish());
    f.finish().expect("HDF5 bytes")
}

/// An HDF5 file of the fixture's z = 50 particles repeated `copies` times (IDs 1, 2, …, so
/// that they stay unique) with a NaN x position at each of the particles `nan_at`: a file of
/// several read windows, for the rule that the first bad value in file order is the one named.
pub fn tiled_hdf5_with_nans(copies: usize, nan_at: &[usize]) -> Vec<u8> {
    let good = std::fs::read(FIXTURE).expect("fixture");
    let (f, _) = gadget::read_file(&mut Cursor::new(&good)).expect("fixture");
    let n = f.ids.len() * copies;
    let tile = |v: &[[f64; 3]]| -> Vec<f32> {
        (0..copies)
            .flat_map(|_| v.iter().flatten().map(|&x| x as f32))
            .collect()
    };
    let mut pos = tile(&f.pos);
    for &i in nan_at {
        pos[3 * i] = f32::NAN;
    }
    hdf5_bytes(&Hdf5Parts {
        pos,
        vel: tile(&f.vel),
        ids: (1..=n as u32).collect(),
        masses: None,
        mass_table: f.header.mass[1],
        time: f.header.time,
        redshift: f.header.redshift,
        total: n as u64,
        box_size: f.header.box_size,
    })
}

/// The same impossible values as [`bad_files`] in HDF5 files (GADGET-4 layout), refused in the
/// same words, naming the dataset where the binary reader names the block; and, first, the
/// file with nothing wrong (message empty).
pub fn bad_hdf5_files() -> Vec<BadFile> {
    let good = std::fs::read(FIXTURE).expect("fixture");
    let (f, _) = gadget::read_file(&mut Cursor::new(&good)).expect("fixture");
    let base = Hdf5Parts {
        pos: f.pos.iter().flatten().map(|&x| x as f32).collect(),
        vel: f.vel.iter().flatten().map(|&x| x as f32).collect(),
        ids: f.ids.iter().map(|&i| i as u32).collect(),
        masses: None,
        mass_table: f.header.mass[1],
        time: f.header.time,
        redshift: f.header.redshift,
        total: f.ids.len() as u64,
        box_size: f.header.box_size,
    };
    let id = |i: usize| f.ids[i];
    let time = f.header.time;
    let with = |edit: &dyn Fn(&mut Hdf5Parts)| {
        let mut p = Hdf5Parts {
            pos: base.pos.clone(),
            vel: base.vel.clone(),
            ids: base.ids.clone(),
            masses: base.masses.clone(),
            ..base
        };
        edit(&mut p);
        hdf5_bytes(&p)
    };
    let file = |name, bytes, message: String| BadFile {
        name,
        bytes,
        message,
    };
    vec![
        file("good_hdf5", with(&|_| {}), String::new()),
        file(
            "nan_position_hdf5",
            with(&|p| p.pos[3 * 12] = f32::NAN),
            format!(
                "PartType1/Coordinates: particle 12 (ID {}): position x is NaN",
                id(12)
            ),
        ),
        file(
            "infinite_velocity_hdf5",
            with(&|p| p.vel[3 * 7 + 2] = f32::INFINITY),
            format!(
                "PartType1/Velocities: particle 7 (ID {}): velocity z is inf",
                id(7)
            ),
        ),
        file(
            "outside_the_box_hdf5",
            with(&|p| p.pos[3 * 3 + 1] = 1.5 * 10_568.75),
            format!(
                "PartType1/Coordinates: particle 3 (ID {}): position y = 15853.125 is outside \
                 the box [0, 10568.75] by more than 105.6875",
                id(3)
            ),
        ),
        file(
            "zero_mass_hdf5",
            with(&|p| {
                let mut m = vec![p.mass_table as f32; p.ids.len()];
                m[5] = 0.0;
                p.masses = Some(m);
            }),
            format!(
                "PartType1/Masses: particle 5 (ID {}): mass 0 is not > 0",
                id(5)
            ),
        ),
        file(
            "negative_mass_hdf5",
            with(&|p| p.mass_table = -1.0),
            "header: invalid header field mass: type 1 has mass -1".to_string(),
        ),
        file(
            "negative_time_hdf5",
            with(&|p| p.time = -1.0),
            "header: invalid header field time: scale factor -1 is not > 0".to_string(),
        ),
        file(
            "inconsistent_redshift_hdf5",
            with(&|p| p.redshift = 2.0),
            format!(
                "header: invalid header field redshift: 2 with time {time}: a(1+z) = {}, not 1",
                time * 3.0
            ),
        ),
        file(
            "count_not_total_hdf5",
            with(&|p| p.total = 32_767),
            "header: invalid header field npart: type 1: the file holds 32768 particles, \
             npart_total says 32767 (num_files = 1)"
                .to_string(),
        ),
    ]
}
