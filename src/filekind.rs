//! What a file on disk is — a Gadget binary snapshot, an HDF5 snapshot, a GADGET-4
//! FoF/SUBFIND catalogue in either format, or a halo finder's file (Rockstar, AHF, VELOCIraptor, HBT+) — decided by content (a file's name only breaks a tie between VELOCIraptor's ASCII groups and particles), in one place:
//! [`sniff`]. Every reader (snapshots, catalogues, `ttt inspect`, `ttt remote upload`, the
//! service's validation of uploads) asks it, so they cannot disagree about a file.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use anyhow::{Context, Result};
use ttt_core::snapshot::SnapshotError;
use ttt_core::snapshot::{ahf, fof_tab, rockstar, rockstar_ascii};

use crate::hdf5;

/// The kind of a file, from its first bytes and (for HDF5) its groups and header attributes.
/// Only what tells the readers apart is looked at; whether the file is sound is the reader's to
/// say, with a message naming what is wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// Not HDF5, and its first record is not a catalogue's 80-byte header: a Gadget binary
    /// snapshot (format 1 or 2), or no Gadget file at all, which the snapshot reader refuses.
    GadgetSnapshot,
    /// A binary (format 1 or 2) catalogue: the header record's marker says 80 bytes (a
    /// snapshot's says 256), directly or after a format-2 label. One corrupt past that marker
    /// still counts, so that reading it says what is wrong.
    GadgetCatalogue,
    /// HDF5 with a snapshot's header (`Header/NumPart_ThisFile`) and no catalogue's.
    Hdf5Snapshot,
    /// An HDF5 catalogue: a `Group` group and `Header/Ngroups_Total`.
    Hdf5Catalogue,
    /// HDF5 that is neither (or whose metadata cannot be read): the snapshot reader says why.
    Hdf5Other,
    /// A Rockstar binary halo file (`halos_<snap>.<chunk>.bin`), by its magic number.
    RockstarCatalogue,
    /// One of Rockstar's text catalogues (`halos_<snap>.<chunk>.ascii`, `out_<snap>.list`), by
    /// its first line: properties only, described but refused as a halo source.
    RockstarAscii,
    /// AHF's halo properties (`<prefix>.AHF_halos`), by its `#ID(1)` header.
    AhfHalos,
    /// AHF's member lists (`<prefix>.AHF_particles`): a count line, then `npart [haloID]`.
    AhfParticles,
    /// VELOCIraptor's `<prefix>.catalog_groups` in HDF5, by its `Group_Size` and
    /// `Offset_unbound` datasets.
    VrGroups,
    /// VELOCIraptor's `<prefix>.catalog_particles` or `.catalog_particles.unbound` in HDF5, by
    /// its `Particle_IDs` and `Num_of_particles_in_groups` (the two differ only by name).
    VrParticles,
    /// VELOCIraptor's `<prefix>.properties` in HDF5, by its `ID`, `hostHaloID` and `Xc`.
    VrProperties,
    /// VELOCIraptor's ASCII `catalog_groups`: two lines of two integers (`ThisTask NProcs`,
    /// `n ntot`), then five values an object (see [`sniff`] for how it is told from particles).
    VrAsciiGroups,
    /// VELOCIraptor's ASCII `catalog_particles` (or `.unbound`): the same header, then an ID a
    /// line.
    VrAsciiParticles,
    /// VELOCIraptor's ASCII `properties`: the same header, then a line of column names from
    /// `ID(1)`.
    VrAsciiProperties,
    /// VELOCIraptor's `<prefix>.siminfo` or `<prefix>.units`: `name : value # type` lines,
    /// which an ASCII set needs for its time, h and units.
    VrInfo,
    /// An HBT+ / HBT-HERONS `SubSnap_<snap>.hdf5` (or `.<k>.hdf5`), by its `Subhalos`,
    /// `SubhaloParticles` and `NumberOfFiles` datasets.
    HbtSubSnap,
}

impl FileKind {
    /// Whether the file is HDF5 (by its signature).
    pub fn is_hdf5(self) -> bool {
        matches!(
            self,
            FileKind::Hdf5Snapshot | FileKind::Hdf5Catalogue | FileKind::Hdf5Other
        )
    }

    /// Whether the file is a halo catalogue: GADGET-4's FoF/SUBFIND (binary or HDF5) or
    /// Rockstar's.
    pub fn is_catalogue(self) -> bool {
        matches!(
            self,
            FileKind::GadgetCatalogue
                | FileKind::Hdf5Catalogue
                | FileKind::RockstarCatalogue
                | FileKind::RockstarAscii
                | FileKind::AhfHalos
                | FileKind::AhfParticles
                | FileKind::VrGroups
                | FileKind::VrParticles
                | FileKind::VrProperties
                | FileKind::VrAsciiGroups
                | FileKind::VrAsciiParticles
                | FileKind::VrAsciiProperties
                | FileKind::VrInfo
                | FileKind::HbtSubSnap
        )
    }

    /// Whether the file is one of VELOCIraptor's, HDF5 or ASCII.
    pub fn is_velociraptor(self) -> bool {
        matches!(
            self,
            FileKind::VrGroups | FileKind::VrParticles | FileKind::VrProperties
        ) || self.is_velociraptor_ascii()
    }

    /// Whether the file is one of VELOCIraptor's ASCII variant (its `.siminfo`/`.units` too).
    pub fn is_velociraptor_ascii(self) -> bool {
        matches!(
            self,
            FileKind::VrAsciiGroups
                | FileKind::VrAsciiParticles
                | FileKind::VrAsciiProperties
                | FileKind::VrInfo
        )
    }

    /// Whether the file is one of AHF's two.
    pub fn is_ahf(self) -> bool {
        matches!(self, FileKind::AhfHalos | FileKind::AhfParticles)
    }
}

/// The kind of the file at `path`: HDF5 when its signature is at byte 0, 512, 1024, … (after a
/// user block, as the format allows), then a catalogue or a snapshot by its header.
///
/// # Errors
/// A file that cannot be read, named.
pub fn sniff(path: &Path) -> Result<FileKind> {
    if hdf5::is_hdf5(path).with_context(|| format!("reading {}", path.display()))? {
        return Ok(hdf5::kind_of(path));
    }
    let mut f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut head = [0u8; 256];
    let mut read = 0;
    while read < head.len() {
        let k = std::io::Read::read(&mut f, &mut head[read..])
            .with_context(|| format!("reading {}", path.display()))?;
        if k == 0 {
            break;
        }
        read += k;
    }
    let head = &head[..read];
    if rockstar::is_rockstar(head) {
        return Ok(FileKind::RockstarCatalogue);
    }
    if rockstar_ascii::is_rockstar_ascii(head) {
        return Ok(FileKind::RockstarAscii);
    }
    if ahf::is_ahf_halos(head) {
        return Ok(FileKind::AhfHalos);
    }
    if ahf::is_ahf_particles(head) {
        return Ok(FileKind::AhfParticles);
    }
    if let Some(kind) = vr_ascii_kind(path, head)? {
        return Ok(kind);
    }
    std::io::Seek::rewind(&mut f).with_context(|| format!("reading {}", path.display()))?;
    match fof_tab::starts_as_catalogue(&mut BufReader::new(f)) {
        Ok(true) => Ok(FileKind::GadgetCatalogue),
        Ok(false) => Ok(FileKind::GadgetSnapshot),
        Err(SnapshotError::Io { offset, source }) => Err(anyhow::Error::new(source)
            .context(format!("reading byte {offset} of {}", path.display()))),
        Err(e) => Err(anyhow::Error::new(e).context(format!("reading {}", path.display()))),
    }
}

/// Whether `line` is exactly two non-negative integers, and their values.
fn two_ints(line: &str) -> Option<(u64, u64)> {
    let mut w = line.split_ascii_whitespace();
    let pair = (w.next()?.parse().ok()?, w.next()?.parse().ok()?);
    w.next().is_none().then_some(pair)
}

/// VELOCIraptor's ASCII files by their first lines (`WriteGroupCatalog`, `WriteProperties`,
/// `WriteSimulationInfo`, `WriteUnitInfo` in `src/io.cxx`).
///
/// `catalog_groups` and `catalog_particles` share their header (`ThisTask NProcs`, then
/// `n ntot`) and both go on one integer a line, so they are told apart by how many values
/// follow the header, counted streaming (the file is read once, never held): `5·n` for groups,
/// `n` for particles. Only when both fit (`n = 0`) or neither does (a cut or corrupt file) does
/// the name decide (`.catalog_groups` vs `.catalog_particles`); with no such name the file is
/// taken for particles, whose reader states the count it lacks.
fn vr_ascii_kind(path: &Path, head: &[u8]) -> Result<Option<FileKind>> {
    // A cut inside a multi-byte character is no VELOCIraptor file either (it writes ASCII).
    let Ok(text) = std::str::from_utf8(head) else {
        return Ok(None);
    };
    let mut lines = text.split('\n');
    let first = lines.next().unwrap_or("");
    if let Some((key, rest)) = first.split_once(" : ") {
        let info = !key.is_empty()
            && key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
            && rest.contains(" # ");
        return Ok(info.then_some(FileKind::VrInfo));
    }
    let (Some(_), Some(second)) = (two_ints(first), lines.next()) else {
        return Ok(None);
    };
    let Some((n, _)) = two_ints(second) else {
        return Ok(None);
    };
    let third = lines.next().unwrap_or("");
    if third.starts_with("ID(") {
        return Ok(Some(FileKind::VrAsciiProperties));
    }
    if !third.trim().is_empty() && third.trim().parse::<i64>().is_err() {
        return Ok(None);
    }
    let values = count_words(path)?.saturating_sub(4);
    let groups_fit = values == n.saturating_mul(5);
    let particles_fit = values == n;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(Some(match (groups_fit, particles_fit) {
        (true, false) => FileKind::VrAsciiGroups,
        (false, true) => FileKind::VrAsciiParticles,
        _ if name.contains(".catalog_groups") => FileKind::VrAsciiGroups,
        _ => FileKind::VrAsciiParticles,
    }))
}

/// The number of whitespace-separated words of the file at `path`, read in blocks.
fn count_words(path: &Path) -> Result<u64> {
    let mut f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut buf = vec![0u8; 1 << 16];
    let (mut words, mut in_word) = (0u64, false);
    loop {
        let k = std::io::Read::read(&mut f, &mut buf)
            .with_context(|| format!("reading {}", path.display()))?;
        if k == 0 {
            return Ok(words);
        }
        for &b in &buf[..k] {
            let space = b.is_ascii_whitespace();
            if !space && !in_word {
                words += 1;
            }
            in_word = !space;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_fixture::FIXTURE;

    fn kind(name: &str) -> FileKind {
        sniff(Path::new(&format!("{FIXTURE}{name}"))).expect("fixture")
    }

    #[test]
    fn the_fixtures_are_told_apart_by_content() {
        assert_eq!(kind("format1/snapshot_000"), FileKind::GadgetSnapshot);
        assert_eq!(kind("format2/snapshot_005"), FileKind::GadgetSnapshot);
        assert_eq!(
            kind("format1/fof_subhalo_tab_005"),
            FileKind::GadgetCatalogue
        );
        assert_eq!(kind("hdf5/snapshot_005.hdf5"), FileKind::Hdf5Snapshot);
        assert_eq!(
            kind("hdf5/fof_subhalo_tab_005.hdf5"),
            FileKind::Hdf5Catalogue
        );
        assert_eq!(kind("rockstar/halos_005.0.ascii"), FileKind::RockstarAscii);
        assert_eq!(
            kind("rockstar/halos_005.0.bin"),
            FileKind::RockstarCatalogue
        );
        // Text is no Gadget file, but only the snapshot reader says so.
        assert_eq!(kind("parameters-usedvalues.txt"), FileKind::GadgetSnapshot);
    }

    #[test]
    fn velociraptor_ascii_files_are_told_apart_by_content_and_count() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let sniffed = |name: &str, text: &str| sniff(&write(name, text)).unwrap();
        // Two objects: ten values for groups; two IDs for particles, whatever the names say.
        let groups = "0 1\n2 2\n3\n4\n0\n3\n0\n2\n0\n0\n-1\n1\n";
        assert_eq!(sniffed("a.catalog_groups", groups), FileKind::VrAsciiGroups);
        assert_eq!(sniffed("x", groups), FileKind::VrAsciiGroups);
        assert_eq!(sniffed("y", "0 1\n2 2\n7\n8\n"), FileKind::VrAsciiParticles);
        // Empty files fit both: the name decides.
        assert_eq!(
            sniffed("e.catalog_groups", "0 1\n0 0\n"),
            FileKind::VrAsciiGroups
        );
        assert_eq!(
            sniffed("e.catalog_particles.unbound", "0 1\n0 0\n"),
            FileKind::VrAsciiParticles
        );
        // A cut groups file fits neither: its name still says groups, so its reader says why.
        assert_eq!(
            sniffed("c.catalog_groups", "0 1\n2 2\n3\n4\n0\n"),
            FileKind::VrAsciiGroups
        );
        assert_eq!(
            sniffed("p.properties", "0 1\n2 2\nID(1) ID_mbp(2) hostHaloID(3)\n"),
            FileKind::VrAsciiProperties
        );
        assert_eq!(
            sniffed(
                "s.siminfo",
                "Cosmological_Sim : 1 # int \nPeriod : 50 # float \n"
            ),
            FileKind::VrInfo
        );
        // Two integers and then words are nothing of VELOCIraptor's.
        assert_eq!(sniffed("t", "0 1\n2 2\nhello\n"), FileKind::GadgetSnapshot);
    }

    #[test]
    fn a_missing_file_is_named() {
        let msg = format!("{:#}", sniff(Path::new("/nonexistent/snap")).unwrap_err());
        assert!(msg.starts_with("reading /nonexistent/snap: "), "{msg}");
    }
}
