//! The correlations' halo selections (§§7–8): the main one, whose per-halo records the run
//! already has (Fig. 11), and the further ones of `correlations.selections`, haloes found at
//! their own snapshot with their own size cut and run through the per-halo stage with the
//! TTT method alone (Fig. 12).

use crate::alignment::MeasuredSpectrum;
use crate::halo::fof::{FofParams, LinkingLength};
use crate::halo::{HaloError, HaloParams, SizeCut, find_haloes};
use crate::progress::Progress;
use crate::spectrum::PowerSpectrum;
use crate::torque::tensors::Mat3;
use crate::torque::tophat::SmoothedDerivatives;

use super::correlate::{Common, Selection, Spectra};
use super::document::{CorrelationSet, Correlations};
use super::error::{AnalysisError, input_error};
use super::haloes::lagrangian_radius;
use super::per_halo::PerHaloRecord;
use super::prepare::Prepared;
use super::spec::{SelectionSpec, ShearMethod};

/// The spin–spin correlations and alignment models of every selection, or `None` when the
/// spec asks for none.
pub(super) fn correlations(
    prep: &Prepared,
    records: &[PerHaloRecord],
    warnings: &mut Vec<String>,
    progress: &dyn Progress,
) -> Result<Option<Correlations>, AnalysisError> {
    let (spec, snaps, roles) = (prep.spec, &prep.snaps, &prep.roles);
    let Some(cspec) = &spec.correlations else {
        return Ok(None);
    };
    progress.report("correlations", 0.0);
    let box_size = prep.box_size;
    if cspec.bins.r_max > 0.5 * box_size {
        warnings.push(format!(
            "correlations: bins beyond half the box ({:.2} Mpc/h) hold only the pairs \
             of the nearest periodic image, an incomplete shell",
            0.5 * box_size
        ));
    }
    let ic_field = prep
        .ic_field
        .as_ref()
        .expect("built when correlations are on");
    let analytic = match cspec.spectrum {
        Some(p) => Some((
            PowerSpectrum::normalized(p.transfer, p.gamma, p.n, p.sigma8)
                .map_err(|e| input_error(format!("correlations.spectrum: {e}")))?,
            "spec",
        )),
        None => prep.context.spectrum.map(|p| (p, "metadata")),
    };
    let d_ic = prep.cosmo.growth(prep.gravity.a_ic);
    let spectra = Spectra {
        analytic,
        measured: MeasuredSpectrum::from_displacement(&ic_field.field).scaled(1.0 / (d_ic * d_ic)),
    };
    let ttt_method = spec
        .correlation_method()
        .expect("a method when correlations are on");
    let common = Common {
        spec: cspec,
        ttt_method,
        ic: roles.ic,
        ic_label: &snaps[roles.ic].label,
        box_size,
        rho_mean: prep.rho_mean,
        spectra: &spectra,
    };
    let mut sets = vec![common.set(&Selection {
        label: &snaps[roles.select].label,
        figure: "11",
        min_particles: spec.haloes.min_particles,
        max_particles: spec.haloes.max_particles,
        at: roles.select,
        records,
        methods: &spec.shear_methods,
    })];
    for (i, selection) in cspec.selections.iter().enumerate() {
        let extra = ExtraSelection {
            prep,
            selection,
            index: i,
            ttt_method,
        };
        if let Some(set) = extra.run(&common, warnings, progress)? {
            sets.push(set);
        }
    }
    progress.report("correlations", 1.0);
    Ok(Some(Correlations {
        errors: cspec.errors,
        ttt_method: ttt_method.name().into(),
        fit_radius: cspec.fit_radius,
        spectrum: spectra.report(&snaps[roles.ic].label, prep.lag.info().grid),
        sets,
    }))
}

/// A further halo selection for the correlations (Fig. 12): haloes found at its own snapshot
/// with its own size cut, with the TTT spins of one method.
struct ExtraSelection<'a> {
    prep: &'a Prepared<'a>,
    selection: &'a SelectionSpec,
    index: usize,
    ttt_method: ShearMethod,
}

impl ExtraSelection<'_> {
    /// The set, or `None` (with a warning) when no halo passes the cut.
    fn run(
        &self,
        common: &Common,
        warnings: &mut Vec<String>,
        progress: &dyn Progress,
    ) -> Result<Option<CorrelationSet>, AnalysisError> {
        let (prep, sel) = (self.prep, self.selection);
        let (spec, snaps, roles) = (prep.spec, &prep.snaps, &prep.roles);
        let field = format!("correlations.selections[{}]", self.index);
        let at = snaps
            .iter()
            .position(|s| s.label == sel.snapshot)
            .ok_or_else(|| {
                let labels: Vec<&str> = snaps.iter().map(|s| s.label.as_str()).collect();
                input_error(format!(
                    "{field}.snapshot: no snapshot is labelled {:?} (there are {labels:?})",
                    sel.snapshot
                ))
            })?;
        if Some(at) == roles.lagrangian {
            return Err(input_error(format!(
                "{field}.snapshot: {:?} holds the Lagrangian positions, not haloes",
                sel.snapshot
            )));
        }
        let min_group = spec.haloes.min_group.min(sel.min_particles + 1).max(2);
        let params = HaloParams {
            fof: FofParams::new(
                LinkingLength::Relative(spec.haloes.linking_length),
                min_group,
            )
            .map_err(HaloError::from)?,
            unbind: prep.halo_params.unbind,
            cut: SizeCut {
                min_exclusive: sel.min_particles,
                max_inclusive: sel.max_particles,
            },
        };
        let catalogue = find_haloes(&snaps[at].snapshot, &prep.cosmo, &params, progress)?;
        progress.check()?;
        if catalogue.haloes.is_empty() {
            warnings.push(format!(
                "{field}: no halo at {:?} has {} < N ≤ {:?}; the selection is left out",
                sel.snapshot, sel.min_particles, sel.max_particles
            ));
            return Ok(None);
        }
        let only = [self.ttt_method];
        let stage = super::per_halo::HaloStage {
            methods: &only,
            third_order: false,
            ..prep.halo_stage()
        };
        let members: Vec<&[u64]> = catalogue.haloes.iter().map(|h| &h.members[..]).collect();
        let mut at_snaps = vec![roles.ic];
        if at != roles.ic {
            at_snaps.push(at);
        }
        let protos = stage.protos(&members, &at_snaps, "selection_haloes", progress)?;
        let radii: Vec<f64> = protos
            .iter()
            .map(|p| lagrangian_radius(p.mass, prep.rho_mean))
            .collect();
        let smoothed: Option<Vec<SmoothedDerivatives>> =
            if super::shear::smooths_the_field(self.ttt_method) {
                let points: Vec<([f64; 3], f64)> = protos
                    .iter()
                    .zip(&radii)
                    .map(|(p, &r)| (p.proto.q_bar, r))
                    .collect();
                let ic_field = prep
                    .ic_field
                    .as_ref()
                    .expect("built when correlations are on");
                Some(ic_field.smoothed_derivatives(&points, &spec.tophat, false, progress)?)
            } else {
                None
            };
        let collapse: Vec<Option<Mat3>> = match &smoothed {
            Some(v) => v.iter().map(|s| Some(s.gradient)).collect(),
            None => vec![None; protos.len()],
        };
        let records = stage.records(protos, 0, &radii, smoothed.as_deref(), &collapse);
        Ok(Some(common.set(&Selection {
            label: &snaps[at].label,
            figure: "12",
            min_particles: sel.min_particles,
            max_particles: sel.max_particles,
            at,
            records: &records,
            methods: &only,
        })))
    }
}
