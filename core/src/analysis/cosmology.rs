//! The run's cosmology: the spec's, held against the headers that carry one, or the headers'
//! own, which must agree with each other and be in range.

use crate::cosmology::Cosmology;

use super::error::{AnalysisError, input_error};
use super::inputs::LabelledMeta;
use super::roles::Roles;
use super::spec::{CosmologySpec, HEADER_COSMOLOGY_RTOL, HeaderCosmology, JobSpec};

/// The cosmology and where it came from (`spec` or `header`).
pub(super) fn cosmology_of(
    snaps: &[LabelledMeta],
    roles: &Roles,
    spec: &JobSpec,
) -> Result<(Cosmology, &'static str), AnalysisError> {
    if let Some(c) = &spec.cosmology {
        if c.headers == HeaderCosmology::Check {
            // The Lagrangian file is left out: a pre-initial glass is often made in a
            // different (static or Einstein–de Sitter) run.
            for s in snaps
                .iter()
                .enumerate()
                .filter(|(i, _)| Some(*i) != roles.lagrangian)
                .map(|(_, s)| s)
            {
                check_header_cosmology(c, s)?;
            }
        }
        return Ok((Cosmology::new(c.omega_m, c.omega_lambda, c.h)?, "spec"));
    }
    let ic = &snaps[roles.ic].meta;
    for s in snaps {
        let t = &s.meta;
        if (t.omega_m - ic.omega_m).abs() > 1e-6
            || (t.omega_lambda - ic.omega_lambda).abs() > 1e-6
            || (t.h - ic.h).abs() > 1e-6
        {
            return Err(input_error(format!(
                "the headers disagree on the cosmology ({:?}: Ω_m {}, Ω_Λ {}, h {}; {:?}: \
                 Ω_m {}, Ω_Λ {}, h {}); give it in the spec's \"cosmology\"",
                snaps[roles.ic].label,
                ic.omega_m,
                ic.omega_lambda,
                ic.h,
                s.label,
                t.omega_m,
                t.omega_lambda,
                t.h
            )));
        }
    }
    let h = if ic.h > 0.0 { ic.h } else { 1.0 };
    if let Some((name, detail)) = Cosmology::out_of_range(ic.omega_m, ic.omega_lambda, h) {
        let key = match name {
            "omega_m" => "Omega0",
            "omega_lambda" => "OmegaLambda",
            _ => "HubbleParam",
        };
        return Err(input_error(format!(
            "snapshot {:?}'s header: {key} = {detail}; give the run's cosmology as the \
             spec's \"cosmology\", with \"headers\": \"ignore\"",
            snaps[roles.ic].label
        )));
    }
    Ok((Cosmology::new(ic.omega_m, ic.omega_lambda, h)?, "header"))
}

/// Fails when a header that carries a cosmology disagrees with the stated one by more than
/// [`HEADER_COSMOLOGY_RTOL`] in any parameter, naming every value that differs. A header
/// without one (Omega0 = 0, as non-cosmological runs write, or h = 0) is not compared.
fn check_header_cosmology(
    stated: &CosmologySpec,
    snap: &LabelledMeta,
) -> Result<(), AnalysisError> {
    let t = &snap.meta;
    if t.omega_m.is_nan() || t.omega_m <= 0.0 {
        return Ok(());
    }
    let differs = |a: f64, b: f64| (a - b).abs() > HEADER_COSMOLOGY_RTOL * a.abs().max(b.abs());
    let mut stated_values = Vec::new();
    let mut header_values = Vec::new();
    for (name, a, key, b) in [
        ("Ω_m", stated.omega_m, "Omega0", t.omega_m),
        ("Ω_Λ", stated.omega_lambda, "OmegaLambda", t.omega_lambda),
        ("h", stated.h, "HubbleParam", t.h),
    ] {
        let absent = key == "HubbleParam" && b <= 0.0;
        if !absent && differs(a, b) {
            stated_values.push(format!("{name} = {a}"));
            header_values.push(format!("{key} = {b}"));
        }
    }
    if stated_values.is_empty() {
        return Ok(());
    }
    Err(input_error(format!(
        "the spec's cosmology (or the simulation's, which a spec without one takes) has {} but \
         snapshot {:?}'s header says {}; correct it, or, if the headers are wrong, set \
         cosmology.headers = \"ignore\"",
        stated_values.join(", "),
        snap.label,
        header_values.join(", "),
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snapshot::SnapshotMeta;

    /// A one-particle snapshot's header saying (Ω_m, Ω_Λ, h).
    fn labelled(label: &str, a: f64, (omega_m, omega_lambda, h): (f64, f64, f64)) -> LabelledMeta {
        LabelledMeta {
            label: label.into(),
            meta: SnapshotMeta {
                redshift: 1.0 / a - 1.0,
                scale_factor: a,
                box_mpc_h: 10.0,
                omega_m,
                omega_lambda,
                h,
                particle_type: 1,
                n_particles: 1,
            },
        }
    }

    const EDS: (f64, f64, f64) = (1.0, 0.0, 0.5);

    fn run_with(
        headers: [(f64, f64, f64); 2],
        stated: Option<(f64, f64, f64, HeaderCosmology)>,
    ) -> Result<(Cosmology, &'static str), AnalysisError> {
        let snaps = [
            labelled("z50", 0.02, headers[0]),
            labelled("z0", 1.0, headers[1]),
        ];
        let roles = Roles {
            ic: 0,
            select: 1,
            others: Vec::new(),
            lagrangian: None,
        };
        let spec = JobSpec {
            cosmology: stated.map(|(omega_m, omega_lambda, h, headers)| CosmologySpec {
                omega_m,
                omega_lambda,
                h,
                headers,
            }),
            ..JobSpec::default()
        };
        cosmology_of(&snaps, &roles, &spec)
    }

    #[test]
    fn a_stated_cosmology_must_agree_with_the_headers() {
        use HeaderCosmology::{Check, Ignore};
        // ΛCDM stated for an Einstein–de Sitter run: refused, naming both sides.
        let err = run_with([EDS; 2], Some((0.3, 0.7, 0.7, Check)))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("Ω_m = 0.3, Ω_Λ = 0.7, h = 0.7")
                && err.contains(
                    "snapshot \"z50\"'s header says Omega0 = 1, OmegaLambda = 0, HubbleParam = 0.5"
                )
                && err.contains("cosmology.headers = \"ignore\""),
            "{err}"
        );
        // Only the parameters that differ are named; the first snapshot that differs is.
        let err = run_with([EDS, (1.0, 0.0, 0.7)], Some((1.0, 0.0, 0.5, Check)))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("has h = 0.5 but snapshot \"z0\"'s header says HubbleParam = 0.7;"),
            "{err}"
        );
        // Told that the headers are wrong, the stated one is used.
        let (c, source) = run_with([EDS; 2], Some((0.3, 0.7, 0.7, Ignore))).unwrap();
        assert_eq!(
            (c.omega_m, c.omega_lambda, c.h, source),
            (0.3, 0.7, 0.7, "spec")
        );
        // The same model agrees, and values typed to four digits agree with the doubles.
        assert!(run_with([EDS; 2], Some((1.0, 0.0, 0.5, Check))).is_ok());
        let planck = (0.3089, 0.6911, 0.6774);
        assert!(run_with([planck; 2], Some((0.309, 0.691, 0.677, Check))).is_ok());
        // A different model at three per cent is not the same one.
        let err = run_with([planck; 2], Some((0.3, 0.6911, 0.6774, Check)))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("Ω_m = 0.3 but") && err.contains("Omega0 = 0.3089;"),
            "{err}"
        );
        // Headers without a cosmology (Omega0 = 0) are not compared.
        assert!(run_with([(0.0, 0.0, 1.0); 2], Some((0.3, 0.7, 0.7, Check))).is_ok());
    }

    #[test]
    fn the_lagrangian_file_is_not_compared() {
        let snaps = [
            labelled("z50", 0.02, EDS),
            labelled("z0", 1.0, EDS),
            labelled("glass", 1.0, (0.3, 0.7, 0.7)),
        ];
        let roles = Roles {
            ic: 0,
            select: 1,
            others: Vec::new(),
            lagrangian: Some(2),
        };
        let spec = JobSpec {
            cosmology: Some(CosmologySpec {
                omega_m: 1.0,
                omega_lambda: 0.0,
                h: 0.5,
                headers: HeaderCosmology::Check,
            }),
            ..JobSpec::default()
        };
        assert!(cosmology_of(&snaps, &roles, &spec).is_ok());
    }

    #[test]
    fn a_header_cosmology_out_of_range_is_named() {
        let err = run_with([(0.3, -1e16, 0.7); 2], None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(
                "snapshot \"z50\"'s header: OmegaLambda = -10000000000000000 is not in [-1, 2]"
            ),
            "{err}"
        );
        let (c, source) = run_with([EDS; 2], None).unwrap();
        assert_eq!((c.omega_m, c.h, source), (1.0, 0.5, "header"));
    }
}
