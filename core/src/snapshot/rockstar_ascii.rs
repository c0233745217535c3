//! Rockstar's text catalogues: `halos_<snap>.<chunk>.ascii` (one per writer, `#id num_p m…`
//! columns) and `out_<snap>.list` (the whole snapshot, `#ID DescID M…` columns), as Rockstar
//! 0.99.9-RC3 writes them (`io/meta_io.c`: `output_ascii`, `gen_merger_catalog` and
//! `print_ascii_header_info`). Both list the haloes' properties and none of their members, so
//! they can be described but not analysed: the members are in the binary
//! `halos_<snap>.<chunk>.bin` files Rockstar writes beside them ([`MEMBERS_ARE_ELSEWHERE`]).
//!
//! The header's `#` lines give the scale factor (`#a = `), the cosmology (`#Om = …; Ol = …;
//! h = …`), the box (`#Box size: … Mpc/h`), the particle mass and the version; every row must
//! have one value per column the first line names.

use std::io::BufRead;

use super::SnapshotError;

/// What to do with a text catalogue, which holds no members.
pub const MEMBERS_ARE_ELSEWHERE: &str = "it lists the haloes' properties but not their \
    member particles, which the analysis needs: Rockstar writes those into its binary \
    halos_<snap>.<chunk>.bin files (one per writer, beside halos_<snap>.<chunk>.ascii, when its \
    configuration has OUTPUT_FORMAT = \"BOTH\" or \"BINARY\"); give those files instead";

/// Which of Rockstar's two text catalogues a file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AsciiKind {
    /// `halos_<snap>.<chunk>.ascii`: one writer's chunk of the box.
    HalosAscii,
    /// `out_<snap>.list`: the whole snapshot, as the merger-tree code reads it.
    OutList,
}

/// What a text catalogue says of its output and its haloes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RockstarAscii {
    /// Which of the two files it is.
    pub kind: AsciiKind,
    /// Scale factor of the output (`#a = `).
    pub scale_factor: f64,
    /// Ω_m, Ω_Λ and h (`#Om = …; Ol = …; h = …`), when stated.
    pub cosmology: Option<[f64; 3]>,
    /// Box side, comoving Mpc/h (`#Box size: `).
    pub box_size: f64,
    /// Particle mass, M☉/h, when stated.
    pub particle_mass: Option<f64>,
    /// The Rockstar version that wrote it, when stated.
    pub version: Option<String>,
    /// Haloes listed.
    pub n_halos: u64,
    /// The member counts of the largest haloes (`num_p` or `Np`), at most five, largest first.
    pub largest: Vec<u64>,
}

/// Whether `head` (a file's first bytes) starts as one of Rockstar's text catalogues.
pub fn is_rockstar_ascii(head: &[u8]) -> bool {
    head.starts_with(b"#id num_p m") || head.starts_with(b"#ID DescID M")
}

fn bad(detail: impl Into<String>) -> SnapshotError {
    SnapshotError::NotFinder {
        finder: "Rockstar",
        detail: detail.into(),
    }
}

/// Reads a whole text catalogue.
///
/// # Errors
/// A first line that is neither file's, a header without the scale factor or the box, a row
/// whose number of values differs from the columns', a count or position that is no number.
pub fn read_ascii(r: impl BufRead) -> Result<RockstarAscii, SnapshotError> {
    let mut lines = r.lines().enumerate();
    let mut next = || -> Result<Option<(usize, String)>, SnapshotError> {
        match lines.next() {
            Some((i, Ok(line))) => Ok(Some((i + 1, line))),
            Some((i, Err(e))) => Err(bad(format!("line {} cannot be read: {e}", i + 1))),
            None => Ok(None),
        }
    };
    let Some((_, first)) = next()? else {
        return Err(bad("the file is empty"));
    };
    let columns: Vec<&str> = first
        .strip_prefix('#')
        .unwrap_or_default()
        .split_whitespace()
        .collect();
    let kind = match columns.first().copied() {
        Some("id") if columns.get(1) == Some(&"num_p") => AsciiKind::HalosAscii,
        Some("ID") if columns.get(1) == Some(&"DescID") => AsciiKind::OutList,
        _ => {
            return Err(bad(format!(
                "its first line {first:?} names neither halos_*.ascii's columns (#id num_p …) \
                 nor out_*.list's (#ID DescID …)"
            )));
        }
    };
    let column = |names: &[&str]| columns.iter().position(|c| names.contains(c));
    let (count_col, x_col) = match kind {
        AsciiKind::HalosAscii => (column(&["num_p"]), column(&["x"])),
        AsciiKind::OutList => (column(&["Np"]), column(&["X"])),
    };
    let (Some(count_col), Some(x_col)) = (count_col, x_col) else {
        return Err(bad(format!(
            "its first line {first:?} lacks the member count or position column"
        )));
    };
    let number = |line: usize, what: &str, word: &str| -> Result<f64, SnapshotError> {
        word.trim()
            .trim_end_matches(';')
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                bad(format!(
                    "line {line}: {what} {word:?} is not a finite number"
                ))
            })
    };
    let (mut a, mut cosmology, mut box_size, mut particle_mass, mut version) =
        (None, None, None, None, None);
    let mut n_halos = 0u64;
    let mut largest: Vec<u64> = Vec::new();
    while let Some((n, line)) = next()? {
        if let Some(meta) = line.strip_prefix('#') {
            if let Some(v) = meta.strip_prefix("a = ") {
                a = Some(number(n, "the scale factor", v)?);
            } else if let Some(v) = meta.strip_prefix("Box size: ") {
                let v = v.trim_end().trim_end_matches("Mpc/h");
                box_size = Some(number(n, "the box size", v)?);
            } else if let Some(v) = meta.strip_prefix("Particle mass: ") {
                let v = v.trim_end().trim_end_matches("Msun/h");
                particle_mass = Some(number(n, "the particle mass", v)?);
            } else if let Some(v) = meta.strip_prefix("Rockstar Version: ") {
                version = Some(v.trim().to_string());
            } else if meta.starts_with("Om = ") {
                let mut values = [f64::NAN; 3];
                for (slot, part) in values.iter_mut().zip(meta.split(';')) {
                    let (_, v) = part.split_once('=').unwrap_or(("", part));
                    *slot = number(n, "a cosmological parameter", v)?;
                }
                cosmology = Some(values);
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let words: Vec<&str> = line.split_whitespace().collect();
        if words.len() != columns.len() {
            return Err(bad(format!(
                "line {n} has {} values, but the first line names {} columns (truncated, or \
                 not a file Rockstar finished)",
                words.len(),
                columns.len()
            )));
        }
        let count: u64 = words[count_col].parse().map_err(|_| {
            bad(format!(
                "line {n}: the member count {:?} is not a whole number",
                words[count_col]
            ))
        })?;
        for w in &words[x_col..x_col + 3] {
            number(n, "a position", w)?;
        }
        n_halos += 1;
        largest.push(count);
        largest.sort_unstable_by(|p, q| q.cmp(p));
        largest.truncate(5);
    }
    let Some(scale_factor) = a.filter(|&a| a > 0.0) else {
        return Err(bad(
            "its header states no positive scale factor (#a = …): not as Rockstar writes it",
        ));
    };
    let Some(box_size) = box_size.filter(|&b| b > 0.0) else {
        return Err(bad(
            "its header states no positive box size (#Box size: … Mpc/h): not as Rockstar \
             writes it",
        ));
    };
    Ok(RockstarAscii {
        kind,
        scale_factor,
        cosmology,
        box_size,
        particle_mass,
        version,
        n_halos,
        largest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "#a = 0.500000\n#Om = 0.300000; Ol = 0.700000; h = 0.700000\n\
        #Particle mass: 1.00000e+10 Msun/h\n#Box size: 100.000000 Mpc/h\n\
        #Rockstar Version: 0.99.9-RC3\n";

    fn halos_ascii() -> String {
        format!(
            "#id num_p mvir x y z\n{HEADER}0 24 1.4e11 1.5 0.2 1.6\n1 300 3e12 50.0 60.0 70.0\n\
             2 20 1e11 99.9 0.0 3.0\n"
        )
    }

    #[test]
    fn both_text_catalogues_are_described_from_their_headers_and_rows() {
        let text = halos_ascii();
        assert!(is_rockstar_ascii(text.as_bytes()));
        let cat = read_ascii(text.as_bytes()).unwrap();
        assert_eq!(cat.kind, AsciiKind::HalosAscii);
        assert_eq!((cat.scale_factor, cat.box_size), (0.5, 100.0));
        assert_eq!(cat.cosmology, Some([0.3, 0.7, 0.7]));
        assert_eq!(cat.particle_mass, Some(1e10));
        assert_eq!(cat.version.as_deref(), Some("0.99.9-RC3"));
        assert_eq!((cat.n_halos, cat.largest.clone()), (3, vec![300, 24, 20]));
        let list =
            format!("#ID DescID Mvir Vmax Rvir Np X Y Z\n{HEADER}7 -1 1e12 100 80 40 1 2 3\n");
        assert!(is_rockstar_ascii(list.as_bytes()));
        let cat = read_ascii(list.as_bytes()).unwrap();
        assert_eq!(cat.kind, AsciiKind::OutList);
        assert_eq!((cat.n_halos, cat.largest), (1, vec![40]));
    }

    #[test]
    fn text_that_lies_is_refused_with_what_is_wrong() {
        let refuse = |text: &str, words: &str| {
            let e = read_ascii(text.as_bytes()).unwrap_err().to_string();
            assert!(e.contains(words), "{words:?} not in {e:?}");
        };
        let text = halos_ascii();
        refuse(&text[..text.len() - 4], "truncated");
        refuse(&text.replace("#a = 0.500000\n", ""), "scale factor");
        refuse(
            &text.replace("#Box size: 100.000000 Mpc/h\n", ""),
            "box size",
        );
        refuse(&text.replace("0 24 ", "0 2.5 "), "whole number");
        refuse(&text.replace("50.0 60.0", "nan 60.0"), "finite");
        refuse("#name value\n1 2\n", "neither");
        refuse("", "empty");
        assert!(!is_rockstar_ascii(b"#ID(1)\thostHalo(2)"));
    }
}
