//! The last stage: from the per-halo records of every halo, the stopping fractions, the rows
//! of Tables 1 and 2 with their histograms, the evolution and subsamples, the document's
//! per-halo records, the correlations and the document itself.

use std::collections::BTreeMap;

use crate::progress::Progress;

use super::document::{self, AnalysisResult, CosmologyInfo, HaloRecord, Provenance, SnapshotInfo};
use super::error::{AnalysisError, input_error};
use super::growth::{GrowthClock, stopping_fractions};
use super::per_halo::PerHaloRecord;
use super::prepare::Prepared;
use super::report;
use super::roles::nominal_redshift;
use super::selections::correlations;
use super::tables::{self, Series};

/// The result document from the records of every halo of the prepared run, in catalogue
/// order: those of [`super::per_halo`] over `0..n`, or over consecutive ranges concatenated.
///
/// # Errors
/// Records that are not one per halo in order, an invalid correlation spectrum, errors of the
/// further correlation selections, or cancellation.
pub fn combine(
    prep: &Prepared,
    records: &[PerHaloRecord],
    progress: &dyn Progress,
) -> Result<AnalysisResult, AnalysisError> {
    let n = prep.n_haloes();
    if records.len() != n {
        return Err(input_error(format!(
            "{} per-halo records for {n} haloes",
            records.len()
        )));
    }
    if let Some((i, r)) = records.iter().enumerate().find(|(i, r)| r.index != *i) {
        return Err(input_error(format!(
            "per-halo record {i} is that of halo {}: the records must be in halo order",
            r.index
        )));
    }
    let (spec, snaps, roles) = (prep.spec, &prep.metas[..], &prep.roles);
    let mut warnings = prep.warnings.clone();
    for &method in &spec.shear_methods {
        let missing = records
            .iter()
            .filter(|r| r.l_model.get(method).is_none())
            .count();
        if missing > 0 {
            warnings.push(format!(
                "{}: {missing} haloes have no prediction (their particles do not span three \
                 dimensions) and are left out of its rows",
                method.name()
            ));
        }
    }

    // Times and growth.
    let a_sel = snaps[roles.select].meta.scale_factor;
    let clock = GrowthClock::new(&prep.cosmo, prep.gravity.a_ic, a_sel);
    let t_sel = clock.t_over_t0(a_sel);

    // Stopping fractions: given, or calibrated per method and rule.
    progress.report("stopping", 0.0);
    let stopping = stopping_fractions(
        spec,
        records,
        (roles.select, &snaps[roles.select].label),
        &clock,
        &mut warnings,
    );
    progress.report("stopping", 1.0);

    // Tables, histograms, evolution, subsamples.
    progress.report("statistics", 0.0);
    let inputs = tables::Inputs {
        snaps,
        roles,
        timeline: &prep.timeline,
        spec,
        records,
        stopping: &stopping,
        clock: &clock,
        t_sel,
    };
    let series = tables::series(&inputs);
    let tables = tables::tables(&series);
    let histograms = report::histograms(&series);
    let evolution = report::evolution(&inputs);
    let subsamples = report::subsamples(&inputs, &series);
    progress.report("statistics", 1.0);

    let haloes = halo_records(prep, records, &series);
    // Spin–spin correlations and the alignment models (§§7–8).
    let correlations = correlations(prep, records, &mut warnings, progress)?;

    let cosmo = &prep.cosmo;
    Ok(AnalysisResult {
        format_version: document::FORMAT_VERSION,
        snapshots: snapshot_info(prep),
        cosmology: CosmologyInfo {
            omega_m: cosmo.omega_m,
            omega_lambda: cosmo.omega_lambda,
            h: cosmo.h,
            source: prep.cosmo_source.into(),
            t0_gyr: cosmo.t0_gyr(),
        },
        lagrangian: prep.lag.info(),
        haloes,
        stopping,
        tables,
        histograms,
        evolution,
        subsamples,
        unbinding: prep.catalogue.summary.clone(),
        correlations,
        warnings,
        provenance: Provenance {
            spec: spec.recorded(),
            code_version: prep.context.code_version.clone(),
            inputs: prep.context.inputs.clone(),
        },
    })
}

/// The snapshots used, in time order, with the Lagrangian one last.
fn snapshot_info(prep: &Prepared) -> Vec<SnapshotInfo> {
    let (snaps, roles) = (&prep.metas, &prep.roles);
    prep.timeline
        .iter()
        .copied()
        .chain(roles.lagrangian)
        .map(|s| {
            let snap = &snaps[s].meta;
            SnapshotInfo {
                label: snaps[s].label.clone(),
                role: roles.name(s).into(),
                z: nominal_redshift(&snaps[s].label, snap),
                z_header: snap.redshift,
                scale_factor: snap.scale_factor,
                t_over_t0: prep.cosmo.time_over_t0(snap.scale_factor),
                n_particles: snap.n_particles,
            }
        })
        .collect()
}

/// The document's per-halo records; their ratios and angles are the table series' own values.
fn halo_records(prep: &Prepared, records: &[PerHaloRecord], series: &[Series]) -> Vec<HaloRecord> {
    let snaps = &prep.metas;
    prep.catalogue
        .haloes
        .iter()
        .zip(records)
        .enumerate()
        .map(|(i, (h, r))| {
            let by_label = |v: &[[f64; 3]]| -> BTreeMap<String, [f64; 3]> {
                prep.timeline
                    .iter()
                    .map(|&s| (snaps[s].label.clone(), v[s]))
                    .collect()
            };
            let l_model: BTreeMap<String, [f64; 3]> = prep
                .spec
                .shear_methods
                .iter()
                .filter_map(|&m| Some((m.name().to_string(), r.l_model.get(m)?)))
                .collect();
            let mut ratio_ic = BTreeMap::new();
            let mut angle_ic = BTreeMap::new();
            let mut ratio_select: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
            for s in series {
                let k = &s.key;
                let (ratio, angle) = (s.amplitude[i], s.angle[i]);
                if s.at_ic {
                    if ratio.is_finite() {
                        ratio_ic.insert(k.method.clone(), ratio);
                    }
                    if angle.is_finite() {
                        angle_ic.insert(k.method.clone(), angle);
                    }
                } else if k.comparison == "TTT/NB"
                    && k.stopping != document::NO_STOPPING
                    && ratio.is_finite()
                {
                    ratio_select
                        .entry(k.method.clone())
                        .or_default()
                        .insert(k.stopping.clone(), ratio);
                }
            }
            HaloRecord {
                id: h.id,
                n_fof: h.n_fof,
                n_bound: h.n_bound,
                mass: r.mass,
                tophat_radius: r.tophat_radius,
                q_bar: r.q_bar,
                x: by_label(&r.x),
                l_true: by_label(&r.l_true),
                l_model,
                l_third: r.l_third,
                delta0: r.delta0,
                lambda1: r.lambda1,
                t_ta_over_t0: r.t_ta,
                t_1d_over_t0: r.t_1d,
                ratio_ic,
                angle_ic_deg: angle_ic,
                ratio_select,
            }
        })
        .collect()
}
