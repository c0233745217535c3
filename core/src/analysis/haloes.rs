//! The haloes at the selection snapshot: found by FoF (with unbinding) or taken from a
//! simulation code's catalogue, with the spec's size cut, and their top-hat radii.

use crate::cosmology::Cosmology;
use crate::halo::catalogue::member_groups;
use crate::halo::fof::{FofParams, LinkingLength};
use crate::halo::unbind::UnbindParams;
use crate::halo::{HaloCatalogue, HaloError, HaloParams, SizeCut, find_haloes, haloes_from_groups};
use crate::progress::Progress;

use super::error::{AnalysisError, input_error};
use super::inputs::{LabelledSnapshot, RunContext};
use super::spec::{HaloSource, JobSpec};

/// The halo finder's parameters from the spec, unbinding with `softening`.
pub(super) fn halo_params(spec: &JobSpec, softening: f64) -> Result<HaloParams, AnalysisError> {
    Ok(HaloParams {
        fof: FofParams::new(
            LinkingLength::Relative(spec.haloes.linking_length),
            spec.haloes.min_group,
        )
        .map_err(HaloError::from)?,
        unbind: spec.haloes.unbind.then(|| UnbindParams {
            hubble_flow: spec.haloes.hubble_flow,
            ..UnbindParams::new(softening)
        }),
        cut: SizeCut {
            min_exclusive: spec.haloes.min_particles,
            max_inclusive: spec.haloes.max_particles,
        },
    })
}

/// The haloes of the selection snapshot that pass the size cut; an error when
/// none does.
pub(super) fn select_haloes(
    selection: &LabelledSnapshot,
    spec: &JobSpec,
    context: &RunContext,
    cosmo: &Cosmology,
    params: &HaloParams,
    progress: &dyn Progress,
) -> Result<HaloCatalogue, AnalysisError> {
    let sel = &selection.snapshot;
    let catalogue: HaloCatalogue = match spec.haloes.source {
        HaloSource::Fof => find_haloes(sel, cosmo, params, progress)?,
        HaloSource::Catalogue => {
            let label = spec.haloes.label.as_deref().unwrap_or_default();
            let given = context.catalogues.iter().find(|c| c.label == label);
            let cat = given.ok_or_else(|| {
                let known: Vec<&str> = context
                    .catalogues
                    .iter()
                    .map(|c| c.label.as_str())
                    .collect();
                input_error(format!(
                    "job spec: haloes.label: no catalogue labelled {label:?} (have {known:?})"
                ))
            })?;
            progress.report("catalogue", 0.0);
            let groups = member_groups(
                &cat.catalogue,
                spec.haloes.objects,
                sel,
                cat.length_unit_mpc_h,
                spec.haloes.min_group,
            )
            .map_err(|e| {
                input_error(format!(
                    "catalogue {label:?} and selection snapshot {:?}: {e}",
                    selection.label
                ))
            })?;
            progress.report("catalogue", 1.0);
            haloes_from_groups(
                sel,
                &groups.groups,
                &groups.numbers,
                cosmo,
                params,
                progress,
            )?
        }
    };
    progress.check()?;
    if catalogue.haloes.is_empty() {
        return Err(input_error(format!(
            "no halo passes the size cut {} < N ≤ {:?} at {:?} ({} FoF groups)",
            spec.haloes.min_particles,
            spec.haloes.max_particles,
            selection.label,
            catalogue.summary.n_fof_groups
        )));
    }
    Ok(catalogue)
}

/// The top-hat radius of a mass at the mean density: (4π/3) ρ̄ R³ = M.
pub(super) fn lagrangian_radius(mass: f64, rho_mean: f64) -> f64 {
    (3.0 * mass / (4.0 * std::f64::consts::PI * rho_mean)).cbrt()
}
