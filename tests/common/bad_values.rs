//! The fixture's z = 50 format-1 file with one value made impossible, and the message every
//! reader (`ttt inspect`, an upload, an analysis) refuses it with.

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
