//! Classic binary Gadget snapshots: format 1 (Fortran records) and format 2 (8-byte block
//! labels before each record), either endianness, 32/64-bit IDs, single/double precision.
//!
//! Values here are in the file's own units (Gadget: kpc/h, 1e10 M☉/h, u = v_pec/√a); see
//! [`super::Snapshot`] for the conversion to internal units.

use std::io::{Read, Seek, Write};

use super::SnapshotError;

/// Gadget file variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Format {
    /// Fortran unformatted records, blocks in the fixed order HEAD, POS, VEL, ID, MASS.
    One,
    /// Each record preceded by an 8-byte-payload record holding a 4-character label and the
    /// size of the following record.
    Two,
}

/// Byte order of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    /// Little-endian.
    Little,
    /// Big-endian.
    Big,
}

/// How a file is laid out on disk (detected on read, chosen on write).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Layout {
    /// Format 1 or 2.
    pub format: Format,
    /// Byte order.
    pub endian: Endian,
    /// Bytes per float of POS, VEL and MASS: 4 or 8.
    pub float_bytes: u8,
    /// Bytes per particle ID: 4 or 8.
    pub id_bytes: u8,
}

/// The 256-byte Gadget header, decoded.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Header {
    /// Particles of each type in this file.
    pub npart: [u32; 6],
    /// Mass of each type (file units); 0 means the masses are in the MASS block.
    pub mass: [f64; 6],
    /// Scale factor a.
    pub time: f64,
    /// Redshift.
    pub redshift: f64,
    /// Star-formation flag.
    pub flag_sfr: i32,
    /// Feedback flag.
    pub flag_feedback: i32,
    /// Particle totals over all files, low and high 32-bit words combined.
    pub npart_total: [u64; 6],
    /// Cooling flag.
    pub flag_cooling: i32,
    /// Number of files in a multi-file snapshot.
    pub num_files: i32,
    /// Box side (file length units).
    pub box_size: f64,
    /// Ω_m.
    pub omega0: f64,
    /// Ω_Λ.
    pub omega_lambda: f64,
    /// h.
    pub hubble_param: f64,
    /// The remaining 96 bytes (bytes 160–255), kept verbatim so that a rewrite is exact
    /// (GADGET-4 stores extra fields there).
    #[serde(skip)]
    pub tail: Vec<u8>,
}

/// One file of a Gadget snapshot, all particle types in file order (type 0 first), file units.
#[derive(Debug, Clone, PartialEq)]
pub struct GadgetFile {
    /// Decoded header.
    pub header: Header,
    /// Positions, `sum(npart)` entries.
    pub pos: Vec<[f64; 3]>,
    /// Velocities (Gadget's u = v_pec/√a for cosmological runs).
    pub vel: Vec<[f64; 3]>,
    /// Particle IDs.
    pub ids: Vec<u64>,
    /// Per-particle masses of the types whose header mass is 0, in file order; empty when the
    /// mass table covers every type present.
    pub masses: Vec<f64>,
}
