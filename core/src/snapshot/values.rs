//! The value checks every snapshot reader makes — the Gadget binary reader here, the HDF5 reader
//! of the service — so that both formats refuse the same files in the same words: finite
//! positions within the box, finite velocities, positive masses, a header whose scale factor
//! and redshift agree, and a single file's counts equal to its totals.
//!
//! The particle checks run over windows of values already decoded (one pass, no copy), and
//! report the first bad value by its index in the window; the reader adds where the window
//! starts and the particle's ID, which it alone can look up.

use super::{Header, SnapshotError};

/// How far a(1+z) may be from 1, relative. Writers store both in double (the GADGET-4 fixture's
/// headers give |a(1+z) − 1| ≤ 1.2e-16); this leaves room for either having gone through single
/// precision (≈ 1e-7) and for nothing a mislabelled or non-cosmological header gives.
pub const SCALE_FACTOR_TOLERANCE: f64 = 1e-6;

/// How far outside [0, box] a position may lie, as a fraction of the box. GADGET wraps positions
/// into [0, box) before writing (the fixture's lie within [0.05, L − 0.015] kpc/h), but a value
/// just below the box can round up to it in single precision, some codes wrap only when they
/// redistribute particles, and an IC generator that never wraps leaves particles up to its
/// largest displacement outside — 0.6 % of the box in the fixture's z = 50 output. The analysis
/// wraps positions anyway; what this catches is garbage (NaN bits, a wrong length unit), which
/// lands far outside.
pub const BOX_TOLERANCE: f64 = 1e-2;

/// The first bad value of a window: the particle's index in the window and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct BadValue {
    /// Index of the particle within the window checked.
    pub index: usize,
    /// What is wrong, naming the field (`position x is NaN`).
    pub detail: String,
}

/// Index of the first component of a flat `[x0, y0, z0, x1, …]` window that fails `ok`.
fn first_bad(flat: &[f64], ok: impl Fn(f64) -> bool) -> Option<usize> {
    flat.iter().position(|&x| !ok(x))
}

fn axis(k: usize) -> char {
    ['x', 'y', 'z'][k % 3]
}

/// `NaN`, `inf` or `-inf`, as a non-finite value is named.
fn not_finite(x: f64) -> Option<&'static str> {
    if x.is_nan() {
        Some("NaN")
    } else if x == f64::INFINITY {
        Some("inf")
    } else if x == f64::NEG_INFINITY {
        Some("-inf")
    } else {
        None
    }
}

/// Checks positions (flat triples, file units) against a box of side `box_size`: finite and in
/// [−t, box + t] with t = [`BOX_TOLERANCE`] · box.
///
/// # Errors
/// The first particle with a bad coordinate: `position x is NaN`,
/// `position y = 12000 is outside the box [0, 10568.75] by more than 105.6875`.
pub fn check_positions(flat: &[f64], box_size: f64) -> Result<(), BadValue> {
    let tol = BOX_TOLERANCE * box_size;
    let (lo, hi) = (-tol, box_size + tol);
    // One comparison pair per value; NaN fails both.
    let Some(k) = first_bad(flat, |x| x >= lo && x <= hi) else {
        return Ok(());
    };
    let x = flat[k];
    let detail = match not_finite(x) {
        Some(name) => format!("position {} is {name}", axis(k)),
        None => format!(
            "position {} = {x} is outside the box [0, {box_size}] by more than {tol}",
            axis(k)
        ),
    };
    Err(BadValue {
        index: k / 3,
        detail,
    })
}

/// Checks velocities (flat triples): finite.
///
/// # Errors
/// The first particle with a non-finite component: `velocity z is inf`.
pub fn check_velocities(flat: &[f64]) -> Result<(), BadValue> {
    let Some(k) = first_bad(flat, f64::is_finite) else {
        return Ok(());
    };
    Err(BadValue {
        index: k / 3,
        detail: format!(
            "velocity {} is {}",
            axis(k),
            not_finite(flat[k]).unwrap_or("not finite")
        ),
    })
}

/// Checks per-particle masses: finite and > 0 (a particle of no mass has no place in a halo's
/// mass or spin, and a negative one is garbage).
///
/// # Errors
/// The first bad mass: `mass is NaN`, `mass 0 is not > 0`.
pub fn check_masses(masses: &[f64]) -> Result<(), BadValue> {
    let Some(i) = first_bad(masses, |m| m.is_finite() && m > 0.0) else {
        return Ok(());
    };
    let m = masses[i];
    let detail = match not_finite(m) {
        Some(name) => format!("mass is {name}"),
        None => format!("mass {m} is not > 0"),
    };
    Err(BadValue { index: i, detail })
}

/// Checks that a header's scale factor and redshift describe the same moment: a(1+z) = 1 to
/// [`SCALE_FACTOR_TOLERANCE`]. Both are assumed finite, a > 0 and z > −1 (checked first by
/// [`Header::validate`], which calls this).
///
/// # Errors
/// [`SnapshotError::InvalidHeader`] for `redshift`:
/// `2 with time 0.5: a(1+z) = 1.5, not 1`.
pub fn check_scale_factor(time: f64, redshift: f64) -> Result<(), SnapshotError> {
    let az = time * (1.0 + redshift);
    if (az - 1.0).abs() <= SCALE_FACTOR_TOLERANCE {
        return Ok(());
    }
    Err(SnapshotError::InvalidHeader {
        field: "redshift",
        detail: format!("{redshift} with time {time}: a(1+z) = {az}, not 1"),
    })
}

/// Checks that a single-file snapshot (`num_files` ≤ 1) holds what its totals say, type by
/// type. The parts of a multi-file set are checked together instead
/// ([`super::gadget::check_part_headers`]), since each holds only its share.
///
/// # Errors
/// [`SnapshotError::InvalidHeader`] for `npart`:
/// `type 1: the file holds 32767 particles, npart_total says 32768 (num_files = 1)`.
pub fn check_single_file_counts(h: &Header) -> Result<(), SnapshotError> {
    if h.num_files > 1 {
        return Ok(());
    }
    for t in 0..6 {
        let (n, total) = (u64::from(h.npart[t]), h.npart_total[t]);
        if n != total {
            return Err(SnapshotError::InvalidHeader {
                field: "npart",
                detail: format!(
                    "type {t}: the file holds {n} particles, npart_total says {total} \
                     (num_files = {})",
                    h.num_files
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_in_the_box_and_within_the_tolerance_pass() {
        let b = 1000.0;
        assert_eq!(
            check_positions(&[0.0, 500.0, 999.9, b, -9.9, b + 9.9], b),
            Ok(())
        );
        assert_eq!(check_positions(&[], b), Ok(()));
    }

    #[test]
    fn bad_positions_name_the_particle_in_the_window_and_the_axis() {
        let b = 1000.0;
        let e = check_positions(&[1.0, 2.0, 3.0, 4.0, f64::NAN, 6.0], b).unwrap_err();
        assert_eq!((e.index, e.detail.as_str()), (1, "position y is NaN"));
        let e = check_positions(&[1.0, 2.0, f64::NEG_INFINITY], b).unwrap_err();
        assert_eq!(e.detail, "position z is -inf");
        let e = check_positions(&[0.0; 6].into_iter().chain([1010.5]).collect::<Vec<_>>(), b)
            .unwrap_err();
        assert_eq!(e.index, 2);
        assert_eq!(
            e.detail,
            "position x = 1010.5 is outside the box [0, 1000] by more than 10"
        );
        let e = check_positions(&[0.0, -10.5, 0.0], b).unwrap_err();
        assert!(
            e.detail.starts_with("position y = -10.5 is outside"),
            "{e:?}"
        );
    }

    #[test]
    fn velocities_must_be_finite() {
        assert_eq!(check_velocities(&[1e4, -3.0, 0.0]), Ok(()));
        let e = check_velocities(&[0.0, 0.0, 0.0, 0.0, 0.0, f64::INFINITY]).unwrap_err();
        assert_eq!((e.index, e.detail.as_str()), (1, "velocity z is inf"));
    }

    #[test]
    fn masses_must_be_positive_and_finite() {
        assert_eq!(check_masses(&[1e-30, 5.0]), Ok(()));
        for (m, want) in [
            (0.0, "mass 0 is not > 0"),
            (-1.0, "mass -1 is not > 0"),
            (f64::NAN, "mass is NaN"),
            (f64::INFINITY, "mass is inf"),
        ] {
            let e = check_masses(&[1.0, m]).unwrap_err();
            assert_eq!((e.index, e.detail.as_str()), (1, want));
        }
    }

    #[test]
    fn scale_factor_and_redshift_must_agree() {
        assert!(check_scale_factor(1.0 / 51.0, 50.0).is_ok());
        // Both rounded through f32 still pass.
        assert!(check_scale_factor(f64::from((1.0f64 / 3.0) as f32), 2.0).is_ok());
        let e = check_scale_factor(0.5, 2.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid header field redshift: 2 with time 0.5: a(1+z) = 1.5, not 1"
        );
        assert!(check_scale_factor(1.0, 1e-5).is_err());
    }

    #[test]
    fn a_single_file_holds_its_totals() {
        let mut h = Header {
            npart: [0, 8, 0, 0, 0, 0],
            mass: [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
            time: 1.0,
            redshift: 0.0,
            flag_sfr: 0,
            flag_feedback: 0,
            npart_total: [0, 8, 0, 0, 0, 0],
            flag_cooling: 0,
            num_files: 1,
            box_size: 1.0,
            omega0: 1.0,
            omega_lambda: 0.0,
            hubble_param: 0.5,
            tail: Vec::new(),
        };
        assert!(check_single_file_counts(&h).is_ok());
        h.npart_total[1] = 9;
        let e = check_single_file_counts(&h).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid header field npart: type 1: the file holds 8 particles, npart_total says 9 \
             (num_files = 1)"
        );
        h.num_files = 0;
        assert!(check_single_file_counts(&h).is_err(), "0 files is one file");
        // A part of a multi-file set holds only its share.
        h.num_files = 2;
        assert!(check_single_file_counts(&h).is_ok());
    }
}
