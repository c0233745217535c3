//! The first stage: the snapshots' roles and consistency, the cosmology, the haloes at the
//! selection snapshot, the particles matched by ID, the Lagrangian positions, the IC
//! displacement field and the smoothing plan, fixed for all haloes so that any range of them
//! evaluates as within the whole run.

use rayon::prelude::*;

use crate::cosmology::Cosmology;
use crate::halo::{HaloCatalogue, HaloParams, default_softening};
use crate::progress::Progress;
use crate::snapshot::ids::IdIndex;
use crate::torque::tophat::{SmoothingPlan, Window};

use super::cosmology::cosmology_of;
use super::error::{AnalysisError, input_error};
use super::haloes::{halo_params, lagrangian_radius, select_haloes};
use super::inputs::{LabelledSnapshot, RunContext};
use super::lagrangian::{IcField, IcRole, LagrangianPositions};
use super::per_halo::HaloStage;
use super::roles::{Roles, check_consistent, resolve_roles};
use super::shear::{self, SelfGravity};
use super::spec::{CollapseMass, CollapseSpec, CollapseWindow, JobSpec, StoppingRule};

/// Where δ0 and λ1 of the stopping times come from.
pub(super) enum Collapse {
    /// Not needed, or no field to smooth.
    None,
    /// The top-hat shear's own smoothing (the paper's).
    Shear,
    /// A batch of their own, with the spec's window and mass: the radii of all haloes.
    Window {
        window: Window,
        plan: SmoothingPlan,
        radii: Vec<f64>,
    },
}

/// A run prepared for its per-halo stage: what every range of haloes shares.
pub struct Prepared<'a> {
    pub(super) snaps: &'a [LabelledSnapshot],
    pub(super) spec: &'a JobSpec,
    pub(super) context: &'a RunContext,
    pub(super) roles: Roles,
    /// The IC, intermediate and selection snapshots in time order.
    pub(super) timeline: Vec<usize>,
    pub(super) cosmo: Cosmology,
    pub(super) cosmo_source: &'static str,
    /// The warnings so far, in order.
    pub(super) warnings: Vec<String>,
    pub(super) box_size: f64,
    pub(super) rho_mean: f64,
    pub(super) gravity: SelfGravity,
    pub(super) halo_params: HaloParams,
    pub(super) catalogue: HaloCatalogue,
    pub(super) indices: Vec<IdIndex>,
    pub(super) lag: LagrangianPositions<'a>,
    pub(super) ic_field: Option<IcField>,
    /// The top-hat radius of every halo.
    pub(super) radii: Vec<f64>,
    /// The top-hat smoothing at the haloes' radii, when a method or δ0 needs it, and whether
    /// it includes the third derivatives.
    pub(super) smoothing: Option<SmoothingPlan>,
    pub(super) third_order_smoothing: bool,
    pub(super) collapse: Collapse,
}

impl Prepared<'_> {
    /// The number of selected haloes, the range [`super::per_halo`] takes its ranges from.
    pub fn n_haloes(&self) -> usize {
        self.catalogue.haloes.len()
    }

    /// The per-halo computations of the spec's methods.
    pub(super) fn halo_stage(&self) -> HaloStage<'_> {
        HaloStage {
            snaps: self.snaps,
            indices: &self.indices,
            lag: &self.lag,
            ic: self.roles.ic,
            box_size: self.box_size,
            cosmo: &self.cosmo,
            gravity: self.gravity,
            methods: &self.spec.shear_methods,
            third_order: self.spec.third_order,
        }
    }
}

/// Prepares the analysis of `snaps` as `spec` says: everything before the per-halo stage.
///
/// # Errors
/// As [`super::run`], for everything but the per-halo stage and the statistics.
pub fn prepare<'a>(
    snaps: &'a [LabelledSnapshot],
    spec: &'a JobSpec,
    context: &'a RunContext,
    progress: &dyn Progress,
) -> Result<Prepared<'a>, AnalysisError> {
    spec.validate()?;
    let roles = resolve_roles(snaps, spec)?;
    check_consistent(snaps, &roles)?;
    let (cosmo, cosmo_source) = cosmology_of(snaps, &roles, spec)?;
    let mut warnings = Vec::new();
    let ic = &snaps[roles.ic].snapshot;
    let sel = &snaps[roles.select].snapshot;
    let box_size = sel.box_mpc_h;
    let timeline = roles.timeline(snaps);

    let softening = spec
        .haloes
        .softening
        .or(context.softening)
        .unwrap_or_else(|| default_softening(box_size, sel.n_particles()));
    let halo_params = halo_params(spec, softening)?;
    let catalogue = select_haloes(
        snaps,
        roles.select,
        spec,
        context,
        &cosmo,
        &halo_params,
        progress,
    )?;
    let mut indices = match_particles(snaps, roles.select, progress)?;

    // Lagrangian positions; the Lagrangian snapshot's index is theirs alone.
    let lag_source = match roles.lagrangian {
        Some(l) => {
            let index = std::mem::replace(&mut indices[l], IdIndex::new(&[])?);
            Some((&snaps[l].snapshot, index, snaps[l].label.as_str()))
        }
        None => None,
    };
    let lag = LagrangianPositions::new(
        ic,
        lag_source,
        &snaps[roles.ic].label,
        if spec.snapshots.ic.is_some() {
            IcRole::Named
        } else {
            IcRole::Earliest
        },
    )?;
    warnings.extend(lag.warning().map(str::to_string));
    progress.check()?;

    let a_ic = ic.scale_factor;
    let gravity = SelfGravity {
        a_ic,
        softening,
        per_g: 2.0 * cosmo.growth_rate(a_ic) / (3.0 * cosmo.omega_m_at(a_ic) * cosmo.hubble(a_ic)),
    };
    let rho_mean = sel.total_mass() / box_size.powi(3);
    let radii = tophat_radii(snaps, roles.ic, &indices[roles.ic], &catalogue, rho_mean)?;

    // The top-hat displacement field, transformed once, and how it is smoothed.
    let want_field_shear = spec
        .shear_methods
        .iter()
        .any(|&m| shear::smooths_the_field(m));
    let needs_collapse = spec.stopping.iter().any(|s| s.rule != StoppingRule::Fixed);
    // The paper's δ0 and λ1 are those of the top-hat shear's own smoothing.
    let collapse_is_tophat = spec.collapse == CollapseSpec::default();
    let needs_smoothing = want_field_shear || (needs_collapse && collapse_is_tophat);
    // The correlations' measured spectrum needs the field even without top-hat smoothing.
    let needs_field = needs_smoothing || spec.correlations.is_some();
    let ic_field = needs_field.then(|| lag.displacement_field(progress));
    progress.check()?;
    let smoothing = match &ic_field {
        Some(f) if needs_smoothing => Some(f.plan(&spec.tophat, &radii, Window::TopHat)),
        _ => None,
    };
    let collapse = match &ic_field {
        Some(_) if needs_collapse && collapse_is_tophat => Collapse::Shear,
        Some(f) if needs_collapse => {
            let window = match spec.collapse.window {
                CollapseWindow::Tophat => Window::TopHat,
                CollapseWindow::Gaussian => Window::Gaussian,
            };
            let radii: Vec<f64> = radii
                .iter()
                .zip(&catalogue.haloes)
                .map(|(&r, h)| {
                    // The FoF group's mass: its members at the bound set's mean mass.
                    let r = match spec.collapse.mass {
                        CollapseMass::Bound => r,
                        CollapseMass::Fof => r * (h.n_fof as f64 / h.n_bound.max(1) as f64).cbrt(),
                    };
                    window.radius_of_equal_mass(r)
                })
                .collect();
            Collapse::Window {
                window,
                plan: f.plan(&spec.tophat, &radii, window),
                radii,
            }
        }
        _ => Collapse::None,
    };

    Ok(Prepared {
        snaps,
        spec,
        context,
        roles,
        timeline,
        cosmo,
        cosmo_source,
        warnings,
        box_size,
        rho_mean,
        gravity,
        halo_params,
        catalogue,
        indices,
        lag,
        ic_field,
        radii,
        smoothing,
        third_order_smoothing: want_field_shear && spec.third_order,
        collapse,
    })
}

/// One index by ID per snapshot; every snapshot must hold every ID of the selection one.
fn match_particles(
    snaps: &[LabelledSnapshot],
    select: usize,
    progress: &dyn Progress,
) -> Result<Vec<IdIndex>, AnalysisError> {
    progress.report("match", 0.0);
    let sel = &snaps[select].snapshot;
    let indices: Vec<IdIndex> = snaps
        .par_iter()
        .map(|s| IdIndex::new(&s.snapshot.ids))
        .collect::<Result<_, _>>()?;
    for (s, index) in snaps.iter().zip(&indices) {
        if let Some(missing) = sel.ids.iter().find(|&&id| index.get(id).is_none()) {
            return Err(input_error(format!(
                "particle ID {missing} of {:?} is not in {:?}: the snapshots must hold the \
                 same particle IDs",
                snaps[select].label, s.label
            )));
        }
    }
    progress.report("match", 1.0);
    Ok(indices)
}

/// The top-hat radius of every halo, from its members' IC masses summed in member order, as
/// the per-halo stage sums them.
fn tophat_radii(
    snaps: &[LabelledSnapshot],
    ic: usize,
    index: &IdIndex,
    catalogue: &HaloCatalogue,
    rho_mean: f64,
) -> Result<Vec<f64>, AnalysisError> {
    let snap = &snaps[ic].snapshot;
    catalogue
        .haloes
        .par_iter()
        .map(|h| {
            let idx = index.indices_of(&h.members, &snaps[ic].label)?;
            let mass: f64 = idx.iter().map(|&i| snap.particle_mass(i)).sum();
            Ok(lagrangian_radius(mass, rho_mean))
        })
        .collect()
}
