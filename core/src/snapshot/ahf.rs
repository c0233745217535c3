//! The Amiga Halo Finder's ASCII output: `<prefix>.AHF_halos` (one row of properties per halo
//! after a `#ID(1) hostHalo(2) …` header naming the columns) and `<prefix>.AHF_particles` (the
//! number of haloes on the first line, then for each halo a line `npart [haloID]` and its
//! `npart` lines `ID [type]`), as AHF 1.0 writes them (`src/libahf/ahf_io.c`,
//! `WriteHalosLegacy` and `WriteParticlesLegacy`, with or without `AHFnewHaloIDs`; the older
//! column names `Mvir(4)` and `Rvir(12)` are read as `Mhalo(4)` and `Rhalo(12)`). Both files
//! list the haloes in the same order; the columns are found by name.
//!
//! Units are AHF's whatever the snapshot's: positions and radii in comoving kpc/h, masses in
//! M☉/h. Neither file states the box, nor the time: AHF puts the redshift only into the files'
//! names (`<prefix>.z0.000.AHF_halos`), which [`redshift_from_name`] reads.
//!
//! A halo's `hostHalo` is the ID of the halo it lies directly inside (-1 or, with AHF's new
//! halo IDs, 0 for none). AHF lists a host's subhaloes' particles among the host's own.
//!
//! In a run with gas and stars, the type column says what each member is (AHF's own codes:
//! 0 gas, 1 dark matter, 4 stars, 5 boundary dark matter, …). Only the dark matter (type 1)
//! is kept: the haloes are analysed in their dark-matter particles, the snapshot's type 1.

use std::io::BufRead;

use super::SnapshotError;
use crate::halo::catalogue::{GroupCatalogue, ListedObject, Unstated, from_listed};

fn bad(detail: impl Into<String>) -> SnapshotError {
    SnapshotError::NotFinder {
        finder: "AHF",
        detail: detail.into(),
    }
}

/// One row of `.AHF_halos`, in AHF's units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AhfHalo {
    /// `ID`: the row number, or AHF's new 64-bit halo ID.
    pub id: i64,
    /// `hostHalo`: the ID of the halo it lies directly inside; -1 or 0 for none.
    pub host: i64,
    /// `npart`: particles listed for it.
    pub npart: u64,
    /// `Mhalo` (`Mvir`), M☉/h.
    pub mass: f64,
    /// `Xc`, `Yc`, `Zc`: comoving kpc/h.
    pub pos: [f64; 3],
    /// `Rhalo` (`Rvir`): comoving kpc/h.
    pub radius_kpc: f64,
}

/// AHF's type code for dark matter, the only members kept.
pub const DARK_MATTER: i64 = 1;

/// A whole `.AHF_particles` file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AhfParticles {
    /// Each halo's member count as listed (every type) and, when the file gives it, its ID.
    pub halos: Vec<(u64, Option<i64>)>,
    /// Every halo's dark-matter member IDs (those of type 1, or all when no type is listed),
    /// in file order.
    pub ids: Vec<u64>,
    /// Where each halo's members end in `ids`.
    pub ends: Vec<usize>,
    /// The particle types listed (the second column), each once, sorted.
    pub types: Vec<i64>,
    /// Members of other types than dark matter, left out of `ids`.
    pub left_out: u64,
}

/// Whether `head` (a file's first bytes) starts as an `.AHF_halos` file.
pub fn is_ahf_halos(head: &[u8]) -> bool {
    head.starts_with(b"#ID(1)") || head.starts_with(b"# ID(1)")
}

/// Whether `head` (a file's first bytes, at least its first two lines) starts as an
/// `.AHF_particles` file: a line holding one count, then a line holding one or two integers
/// (the first halo's `npart [haloID]`), or nothing (no halo).
pub fn is_ahf_particles(head: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(head.get(..head.len().min(256)).unwrap_or(head)) else {
        // A cut inside a multi-byte character is still no AHF file (AHF writes ASCII).
        return false;
    };
    let mut lines = text.split('\n');
    let ints = |l: &str| {
        let words: Vec<&str> = l.split_whitespace().collect();
        if words.iter().all(|w| w.parse::<i64>().is_ok()) {
            Some(words.len())
        } else {
            None
        }
    };
    match (lines.next(), lines.next()) {
        (Some(first), Some(second)) => {
            ints(first) == Some(1) && matches!(ints(second), Some(0..=2))
        }
        _ => false,
    }
}

/// The redshift in an AHF file name (`<prefix>.z0.000.AHF_halos` → 0), if it holds one.
pub fn redshift_from_name(name: &str) -> Option<f64> {
    let at = name.rfind(".z")?;
    let rest = &name[at + 2..];
    let end = rest.find(".AHF_")?;
    rest[..end]
        .parse::<f64>()
        .ok()
        .filter(|z| z.is_finite() && *z >= 0.0)
}

/// The columns of `.AHF_halos` this reader needs, by the header's names.
struct Columns {
    id: usize,
    host: usize,
    npart: usize,
    mass: usize,
    pos: [usize; 3],
    radius: usize,
    count: usize,
}

fn columns(header: &str) -> Result<Columns, SnapshotError> {
    let names: Vec<&str> = header
        .trim_start_matches('#')
        .split_whitespace()
        .map(|w| w.split('(').next().unwrap_or(w))
        .collect();
    let find = |wanted: &[&str]| {
        names
            .iter()
            .position(|n| wanted.contains(n))
            .ok_or_else(|| {
                bad(format!(
                    "its header names no column {} (it names {})",
                    wanted.join(" or "),
                    names.join(" ")
                ))
            })
    };
    Ok(Columns {
        id: find(&["ID"])?,
        host: find(&["hostHalo"])?,
        npart: find(&["npart"])?,
        mass: find(&["Mhalo", "Mvir"])?,
        pos: [find(&["Xc"])?, find(&["Yc"])?, find(&["Zc"])?],
        radius: find(&["Rhalo", "Rvir"])?,
        count: names.len(),
    })
}

/// Reads an `.AHF_halos` file.
///
/// # Errors
/// No `#ID(1) …` header, a column this reader needs missing, a row of another number of
/// columns, a value that is not a number (or not finite), a negative count or radius, an ID
/// twice, read errors. Messages name the line.
pub fn read_halos(r: impl BufRead) -> Result<Vec<AhfHalo>, SnapshotError> {
    let mut lines = r.lines().enumerate();
    let io = |source| SnapshotError::Io { offset: 0, source };
    let header = match lines.next() {
        Some((_, line)) => line.map_err(io)?,
        None => return Err(bad("the file is empty (an .AHF_halos file starts #ID(1))")),
    };
    if !is_ahf_halos(header.as_bytes()) {
        return Err(bad(
            "its first line is not the #ID(1) hostHalo(2) … header of an .AHF_halos file",
        ));
    }
    let c = columns(&header)?;
    let mut halos = Vec::new();
    let mut ids = std::collections::HashSet::new();
    for (k, line) in lines {
        let line = line.map_err(io)?;
        let n = k + 1;
        if line.trim().is_empty() || line.starts_with('#') {
            continue;
        }
        let words: Vec<&str> = line.split_whitespace().collect();
        if words.len() != c.count {
            return Err(bad(format!(
                "line {n} has {} columns, the header names {} (a truncated or edited file)",
                words.len(),
                c.count
            )));
        }
        let int = |i: usize| {
            words[i].parse::<i64>().map_err(|_| {
                bad(format!(
                    "line {n}, column {}: {:?} is not an integer",
                    i + 1,
                    words[i]
                ))
            })
        };
        let float = |i: usize| {
            words[i]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    bad(format!(
                        "line {n}, column {}: {:?} is not a finite number",
                        i + 1,
                        words[i]
                    ))
                })
        };
        // AHF's new halo IDs are unsigned 64-bit; those above i64's range do not occur (AHF
        // builds them from the snapshot number and the halo's index).
        let id = int(c.id)?;
        let npart = u64::try_from(int(c.npart)?)
            .map_err(|_| bad(format!("line {n}: npart is negative")))?;
        let radius_kpc = float(c.radius)?;
        if radius_kpc < 0.0 {
            return Err(bad(format!("line {n}: the radius is negative")));
        }
        if !ids.insert(id) {
            return Err(bad(format!("line {n}: halo ID {id} is listed twice")));
        }
        halos.push(AhfHalo {
            id,
            host: int(c.host)?,
            npart,
            mass: float(c.mass)?,
            pos: [float(c.pos[0])?, float(c.pos[1])?, float(c.pos[2])?],
            radius_kpc,
        });
    }
    Ok(halos)
}

/// Reads an `.AHF_particles` file.
///
/// # Errors
/// A first line that is not the number of haloes, a halo line that is not `npart [haloID]`,
/// fewer ID lines than a halo's `npart` (a truncated file), more haloes or lines than the
/// first line says, a negative ID, read errors. Messages name the line.
pub fn read_particles(r: impl BufRead) -> Result<AhfParticles, SnapshotError> {
    let io = |source| SnapshotError::Io { offset: 0, source };
    let mut lines = r.lines().enumerate().map(|(k, l)| (k + 1, l));
    // The next line that is not blank, with its number.
    let mut next = || -> Result<Option<(usize, String)>, SnapshotError> {
        for (n, line) in lines.by_ref() {
            let line = line.map_err(io)?;
            if !line.trim().is_empty() {
                return Ok(Some((n, line)));
            }
        }
        Ok(None)
    };
    let Some((_, first)) = next()? else {
        return Err(bad(
            "the file is empty (an .AHF_particles file starts with its number of haloes)",
        ));
    };
    let n_halos: u64 = first.trim().parse().map_err(|_| {
        bad(format!(
            "its first line {first:?} is not the number of haloes of an .AHF_particles file"
        ))
    })?;
    let mut out = AhfParticles::default();
    let mut types = std::collections::BTreeSet::new();
    for h in 0..n_halos {
        let Some((n, line)) = next()? else {
            return Err(bad(format!(
                "it ends after {h} of the {n_halos} haloes its first line says (truncated)"
            )));
        };
        let words: Vec<&str> = line.split_whitespace().collect();
        let count = words.first().and_then(|w| w.parse::<u64>().ok());
        let id = words.get(1).map(|w| w.parse::<i64>());
        let (count, id) = match (count, id, words.len()) {
            (Some(c), None, 1) => (c, None),
            (Some(c), Some(Ok(id)), 2) => (c, Some(id)),
            _ => {
                return Err(bad(format!(
                    "line {n} should start halo {h} as npart [haloID], but is {line:?}"
                )));
            }
        };
        // A stated count is not trusted for the allocation: the lines must be there.
        out.ids.reserve(count.min(1 << 16) as usize);
        for k in 0..count {
            let Some((m, line)) = next()? else {
                return Err(bad(format!(
                    "halo {h} (line {n}) lists {count} particles, but the file ends after {k} \
                     (truncated)"
                )));
            };
            let mut words = line.split_whitespace();
            let id = words.next().and_then(|w| w.parse::<u64>().ok());
            let ty = words.next().map(|w| w.parse::<i64>());
            match (id, ty, words.next()) {
                (Some(id), None, None) => out.ids.push(id),
                (Some(id), Some(Ok(t)), None) => {
                    if t == DARK_MATTER {
                        out.ids.push(id);
                    } else {
                        out.left_out += 1;
                    }
                    types.insert(t);
                }
                _ => {
                    return Err(bad(format!(
                        "line {m} (member {k} of halo {h}, which lists {count}) should be \
                         ID [type], but is {line:?}"
                    )));
                }
            }
        }
        out.halos.push((count, id));
        out.ends.push(out.ids.len());
    }
    if let Some((n, line)) = next()? {
        return Err(bad(format!(
            "line {n} ({line:?}) follows the last of the {n_halos} haloes its first line says"
        )));
    }
    out.types = types.into_iter().collect();
    Ok(out)
}

/// The catalogue of an AHF output: the haloes of `.AHF_halos` with their members from
/// `.AHF_particles`, hosts (no `hostHalo`) as the groups and the haloes inside another as the
/// subhaloes. `redshift` is the output's when known (from the file names); without it the
/// catalogue's time is [`Unstated`] and it is matched to a snapshot by its members alone.
/// Lengths are AHF's kpc/h.
///
/// # Errors
/// The two files' haloes disagree (their number, a halo's `npart`, its ID), a `hostHalo` that
/// is no halo's ID, hosts that form a loop.
pub fn to_catalogue(
    halos: &[AhfHalo],
    particles: &AhfParticles,
    redshift: Option<f64>,
) -> Result<GroupCatalogue, SnapshotError> {
    if halos.len() != particles.halos.len() {
        return Err(SnapshotError::Inconsistent(format!(
            "the .AHF_halos file lists {} haloes, the .AHF_particles file {}: they are not of \
             one AHF run",
            halos.len(),
            particles.halos.len()
        )));
    }
    let index: std::collections::HashMap<i64, usize> =
        halos.iter().enumerate().map(|(i, h)| (h.id, i)).collect();
    if particles.ends.len() != particles.halos.len() {
        return Err(SnapshotError::Inconsistent(
            "the .AHF_particles file's member ranges do not match its haloes".into(),
        ));
    }
    let mut start = 0usize;
    let mut objects = Vec::with_capacity(halos.len());
    for (i, ((h, &(count, id)), &end)) in halos
        .iter()
        .zip(&particles.halos)
        .zip(&particles.ends)
        .enumerate()
    {
        if count != h.npart || id.is_some_and(|id| id != h.id && id != i as i64) {
            return Err(SnapshotError::Inconsistent(format!(
                "halo {i} is ID {} with npart = {} in .AHF_halos, but {}with {count} particles \
                 in .AHF_particles: they are not of one AHF run",
                h.id,
                h.npart,
                id.map(|id| format!("ID {id} ")).unwrap_or_default()
            )));
        }
        let parent = match index.get(&h.host) {
            Some(&p) if p != i => Some(p),
            _ if h.host == -1 || h.host == 0 => None,
            _ => {
                return Err(SnapshotError::Inconsistent(format!(
                    "halo ID {} has hostHalo {}, which is no halo's ID in .AHF_halos",
                    h.id, h.host
                )));
            }
        };
        if end < start || end > particles.ids.len() {
            return Err(SnapshotError::Inconsistent(format!(
                "halo {i}'s members end at {end}, outside the {} IDs read",
                particles.ids.len()
            )));
        }
        objects.push(ListedObject {
            pos: h.pos,
            mass: h.mass,
            radius: h.radius_kpc,
            parent,
            members: particles.ids[start..end].to_vec(),
        });
        start = end;
    }
    let listed = from_listed(&objects).map_err(|i| {
        SnapshotError::Inconsistent(format!(
            "the hostHalo chain of halo ID {} does not end at a host (a loop)",
            halos[i].id
        ))
    })?;
    let scale_factor = redshift.map_or(f64::NAN, |z| 1.0 / (1.0 + z));
    Ok(GroupCatalogue {
        scale_factor,
        redshift: redshift.unwrap_or(f64::NAN),
        box_size: f64::NAN,
        groups: listed.groups,
        subhaloes: listed.subhaloes,
        member_ids: Some(listed.members),
        length_unit_mpc_h: Some(1e-3),
        unstated: Unstated {
            time: redshift.is_none(),
            box_size: true,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const HALOS: &str = "#ID(1)\thostHalo(2)\tnumSubStruct(3)\tMhalo(4)\tnpart(5)\tXc(6)\tYc(7)\tZc(8)\tVXc(9)\tVYc(10)\tVZc(11)\tRhalo(12)\n\
        0\t-1\t1\t3e12\t5\t1000.0\t2000.0\t3000.0\t0\t0\t0\t150.0\n\
        1\t0\t0\t1e12\t2\t1010.0\t2000.0\t3000.0\t0\t0\t0\t50.0\n\
        2\t-1\t0\t2e12\t3\t5000.0\t5000.0\t5000.0\t0\t0\t0\t100.0\n";
    const PARTICLES: &str = "              3\n5 0\n10\t1\n11\t1\n12\t1\n13\t1\n14\t1\n\
        2 1\n13\t1\n14\t1\n3 2\n20\t1\n21\t1\n22\t1\n";

    #[test]
    fn the_two_files_read_back_as_hosts_and_subhaloes() {
        assert!(is_ahf_halos(HALOS.as_bytes()));
        assert!(is_ahf_particles(PARTICLES.as_bytes()));
        assert!(!is_ahf_particles(HALOS.as_bytes()));
        assert!(!is_ahf_halos(PARTICLES.as_bytes()));
        let halos = read_halos(HALOS.as_bytes()).unwrap();
        assert_eq!(halos.len(), 3);
        assert_eq!(halos[1].host, 0);
        assert_eq!(halos[2].pos, [5000.0; 3]);
        let particles = read_particles(PARTICLES.as_bytes()).unwrap();
        assert_eq!(particles.halos, [(5, Some(0)), (2, Some(1)), (3, Some(2))]);
        assert_eq!(particles.types, [1]);
        let cat = to_catalogue(&halos, &particles, Some(0.0)).unwrap();
        assert_eq!((cat.groups.len(), cat.subhaloes.len()), (2, 1));
        let m = cat.member_ids.as_ref().unwrap();
        let ids = |r: &crate::halo::catalogue::ObjectMembers| m.ids[r.start..r.end].to_vec();
        // The host's own list already holds its subhalo's particles: each once.
        assert_eq!(ids(&m.groups[0]), [10, 11, 12, 13, 14]);
        assert_eq!(ids(&m.groups[1]), [20, 21, 22]);
        assert_eq!(ids(&m.subhaloes[0]), [13, 14]);
        assert_eq!(cat.subhaloes[0].group, Some(0));
        assert_eq!(cat.scale_factor, 1.0);
        assert!(cat.unstated.box_size && !cat.unstated.time);
        let unnamed = to_catalogue(&halos, &particles, None).unwrap();
        assert!(unnamed.unstated.time && unnamed.is_of_output(0.5));
    }

    #[test]
    fn only_the_dark_matter_of_a_hydro_run_is_kept() {
        // Halo 0 has two gas and one star particle among its members (AHF codes 0 and 4), one
        // of the gas particles also in its subhalo; halo 2 is all gas but one particle.
        let hydro = "              3\n8 0\n10\t1\n90\t0\n11\t1\n12\t1\n91\t4\n13\t1\n92\t0\n14\t1\n\
            3 1\n13\t1\n92\t0\n14\t1\n4 2\n93\t0\n20\t1\n94\t0\n95\t0\n";
        let mut halos = read_halos(HALOS.as_bytes()).unwrap();
        (halos[0].npart, halos[1].npart, halos[2].npart) = (8, 3, 4);
        let particles = read_particles(hydro.as_bytes()).unwrap();
        assert_eq!(particles.types, [0, 1, 4]);
        assert_eq!(particles.left_out, 7);
        assert_eq!(particles.halos, [(8, Some(0)), (3, Some(1)), (4, Some(2))]);
        let cat = to_catalogue(&halos, &particles, Some(0.0)).unwrap();
        let m = cat.member_ids.as_ref().unwrap();
        let ids = |r: &crate::halo::catalogue::ObjectMembers| m.ids[r.start..r.end].to_vec();
        assert_eq!(ids(&m.groups[0]), [10, 11, 12, 13, 14]);
        assert_eq!(ids(&m.groups[1]), [20]);
        assert_eq!(ids(&m.subhaloes[0]), [13, 14]);
        // The halos file's npart counts every type: it must still match the listed count.
        halos[2].npart = 1;
        let e = to_catalogue(&halos, &particles, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not of one AHF run"), "{e}");
    }

    #[test]
    fn a_stated_count_past_the_file_is_refused_without_allocating_it() {
        let huge = "1\n18446744073709551615 0\n10\t1\n";
        let e = read_particles(huge.as_bytes()).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
    }

    #[test]
    fn the_redshift_is_read_from_ahfs_file_names() {
        assert_eq!(redshift_from_name("snap_005.z0.000.AHF_halos"), Some(0.0));
        assert_eq!(redshift_from_name("run.z2.513.AHF_particles"), Some(2.513));
        assert_eq!(redshift_from_name("halos.txt"), None);
    }

    #[test]
    fn files_that_lie_are_refused_with_what_is_wrong() {
        let refuse_halos = |text: &str, words: &str| {
            let e = read_halos(text.as_bytes()).unwrap_err().to_string();
            assert!(e.contains(words), "{words:?} not in {e:?}");
        };
        refuse_halos("# nothing\n", "header");
        refuse_halos(&HALOS[..HALOS.len() - 8], "columns");
        refuse_halos(&HALOS.replace("1010.0", "nan"), "not a finite number");
        refuse_halos(&HALOS.replace("Rhalo(12)", "R(12)"), "Rhalo or Rvir");
        refuse_halos(&HALOS.replace("\n2\t-1", "\n1\t-1"), "listed twice");
        let refuse_particles = |text: &str, words: &str| {
            let e = read_particles(text.as_bytes()).unwrap_err().to_string();
            assert!(e.contains(words), "{words:?} not in {e:?}");
        };
        refuse_particles(&PARTICLES[..PARTICLES.len() - 6], "truncated");
        refuse_particles(&PARTICLES.replace("   3\n", "   2\n"), "follows the last");
        refuse_particles(&PARTICLES.replace("   3\n", "   4\n"), "ends after 3");
        refuse_particles(&PARTICLES.replace("11\t1", "-11\t1"), "ID [type]");
        refuse_particles("x\n", "number of haloes");
        let halos = read_halos(HALOS.as_bytes()).unwrap();
        let mismatch =
            read_particles(PARTICLES.replace("2 1\n", "3 1\n15\t1\n").as_bytes()).unwrap();
        let e = to_catalogue(&halos, &mismatch, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not of one AHF run"), "{e}");
        let particles = read_particles(PARTICLES.as_bytes()).unwrap();
        let mut orphan = halos.clone();
        orphan[1].host = 7;
        let e = to_catalogue(&orphan, &particles, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no halo's ID"), "{e}");
        let mut looped = halos;
        looped[0].host = 1;
        let e = to_catalogue(&looped, &particles, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("loop"), "{e}");
    }
}
