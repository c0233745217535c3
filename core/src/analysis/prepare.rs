//! The first stage: the snapshots' roles and consistency, the cosmology, the haloes at the
//! selection snapshot, the particles matched by ID, the Lagrangian positions, the IC
//! displacement field and the smoothing plan, fixed for all haloes so that any range of them
//! evaluates as within the whole run.

use std::borrow::Cow;
use std::sync::Arc;

use rayon::prelude::*;

use crate::cosmology::Cosmology;
use crate::halo::{HaloCatalogue, HaloParams, default_softening};
use crate::progress::Progress;
use crate::snapshot::ids::IdIndex;
use crate::snapshot::{Snapshot, SnapshotError};
use crate::torque::tophat::{SmoothingPlan, Window};

use super::cosmology::cosmology_of;
use super::error::{AnalysisError, input_error};
use super::haloes::{halo_params, lagrangian_radius, select_haloes};
use super::inputs::{LabelledMeta, LabelledSnapshot, RunContext, SnapshotSource};
use super::lagrangian::{IcField, IcRole, LagrangianPositions};
use super::per_halo::HaloStage;
use super::roles::{Roles, check_consistent, check_read, resolve_roles};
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
    /// The snapshots as the run keeps them: the selected haloes' members only, or whole when
    /// the correlations find haloes of their own (the Lagrangian one's particles are in `lag`).
    pub(super) snaps: Vec<LabelledSnapshot>,
    /// Every snapshot's header, as read before its particles.
    pub(super) metas: Vec<LabelledMeta>,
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
    /// Each snapshot's index by ID (one shared by every snapshot cut to the members).
    pub(super) indices: Vec<Arc<IdIndex>>,
    pub(super) lag: LagrangianPositions<'static>,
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

    /// The particles the run holds of each snapshot, by label: the selected haloes' members
    /// of every snapshot it has cut, all of those it keeps whole, none of those it has not read.
    pub fn particles_held(&self) -> Vec<(String, usize)> {
        self.snaps
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let held = if Some(i) == self.roles.lagrangian {
                    self.lag.particles_held()
                } else {
                    s.snapshot.n_particles()
                };
                (s.label.clone(), held)
            })
            .collect()
    }

    /// The per-halo computations of the spec's methods.
    pub(super) fn halo_stage(&self) -> HaloStage<'_> {
        HaloStage {
            snaps: &self.snaps,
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

/// Which particles of the snapshots the run keeps once they have served whole, and where.
struct Keeper {
    /// The selection snapshot's IDs, every other snapshot's checked against them.
    selection: IdIndex,
    n_selection: usize,
    /// Per particle of the selection snapshot: its place among the selected haloes' members
    /// (in selection order), `u32::MAX` if it is none; `None` keeps every particle in place.
    rank: Option<Vec<u32>>,
    /// The members' IDs by that place: the index of every cut snapshot, which holds them in
    /// that order.
    members: Arc<IdIndex>,
    n_members: usize,
}

impl Keeper {
    fn new(
        selection: IdIndex,
        sel: &Snapshot,
        catalogue: &HaloCatalogue,
        keep_all: bool,
    ) -> Result<Self, AnalysisError> {
        let n_selection = sel.n_particles();
        if keep_all {
            return Ok(Self {
                selection,
                n_selection,
                rank: None,
                members: Arc::new(IdIndex::new(&[])?),
                n_members: n_selection,
            });
        }
        let mut is_member = vec![false; n_selection];
        for id in catalogue.haloes.iter().flat_map(|h| &h.members) {
            if let Some(j) = selection.get(*id) {
                is_member[j] = true;
            }
        }
        let mut rank = vec![u32::MAX; n_selection];
        let mut ids = Vec::new();
        for (j, _) in is_member.iter().enumerate().filter(|(_, m)| **m) {
            rank[j] = ids.len() as u32;
            ids.push(sel.ids[j]);
        }
        Ok(Self {
            selection,
            n_selection,
            rank: Some(rank),
            members: Arc::new(IdIndex::new(&ids)?),
            n_members: ids.len(),
        })
    }

    /// Checks that `snap` holds the selection's IDs: each once, and none other (the counts
    /// are equal, checked from the headers).
    fn check_ids(
        &self,
        snap: &Snapshot,
        label: &str,
        selection_label: &str,
    ) -> Result<(), AnalysisError> {
        let mut seen = vec![false; self.n_selection];
        for &id in &snap.ids {
            let Some(j) = self.selection.get(id) else {
                return Err(input_error(format!(
                    "particle ID {id} of {label:?} is not in {selection_label:?}: the \
                     snapshots must hold the same particle IDs"
                )));
            };
            if std::mem::replace(&mut seen[j], true) {
                return Err(SnapshotError::Invalid(format!(
                    "particle ID {id} occurs more than once"
                ))
                .into());
            }
        }
        Ok(())
    }

    /// Drops the particles of `snap` the run does not keep and puts the others in members'
    /// order, so that one index serves every cut snapshot; returns that index.
    fn cut(&self, snap: &mut Snapshot) -> Result<Arc<IdIndex>, AnalysisError> {
        let Some(rank) = &self.rank else {
            return Ok(Arc::new(IdIndex::new(&snap.ids)?));
        };
        let slots: Vec<u32> = snap
            .ids
            .par_iter()
            .map(|&id| self.selection.get(id).map_or(u32::MAX, |j| rank[j]))
            .collect();
        snap.gather(&slots, self.n_members);
        Ok(Arc::clone(&self.members))
    }
}

/// Prepares the analysis of the snapshots of `source` as `spec` says: everything before the
/// per-halo stage. Each snapshot is read once: the selection one first (the haloes), then the
/// IC and Lagrangian ones (q and the IC field), then the others; each is cut to the selected
/// haloes' members once it has served whole, so that the run holds at most three snapshots
/// whole and of the rest only what the haloes need.
///
/// # Errors
/// As [`super::run`], for everything but the per-halo stage and the statistics.
pub fn prepare<'a, S: SnapshotSource + ?Sized>(
    source: &S,
    spec: &'a JobSpec,
    context: &'a RunContext,
    progress: &dyn Progress,
) -> Result<Prepared<'a>, AnalysisError> {
    spec.validate()?;
    let metas = source.headers()?;
    let roles = resolve_roles(&metas, spec)?;
    check_consistent(&metas, &roles)?;
    let (cosmo, cosmo_source) = cosmology_of(&metas, &roles, spec)?;
    let mut warnings = Vec::new();
    // Those a role or a correlation selection needs, each read once; reported as `reading`.
    let keep_all = spec
        .correlations
        .as_ref()
        .is_some_and(|c| !c.selections.is_empty());
    let needed = |s: usize| {
        s == roles.select
            || s == roles.ic
            || Some(s) == roles.lagrangian
            || roles.others.contains(&s)
            || keep_all
    };
    let to_read = (0..metas.len()).filter(|&s| needed(s)).count();
    let done = std::cell::Cell::new(0);
    let read = |i: usize| -> Result<LabelledSnapshot, AnalysisError> {
        let snapshot = source.read(i)?;
        done.set(done.get() + 1);
        progress.report("reading", done.get() as f64 / to_read as f64);
        check_read(&metas[i], &snapshot)?;
        Ok(LabelledSnapshot {
            label: metas[i].label.clone(),
            snapshot,
        })
    };
    let box_size = metas[roles.select].meta.box_mpc_h;
    let timeline = roles.timeline(&metas);
    // Snapshots not read (yet) stand as their headers, without particles.
    let mut snaps: Vec<LabelledSnapshot> = metas
        .iter()
        .map(|m| LabelledSnapshot {
            label: m.label.clone(),
            snapshot: Snapshot::without_particles(&m.meta),
        })
        .collect();
    let none = Arc::new(IdIndex::new(&[])?);
    let mut indices: Vec<Arc<IdIndex>> = vec![none; metas.len()];

    // The haloes, at the selection snapshot whole.
    let mut sel = read(roles.select)?;
    let softening = spec
        .haloes
        .softening
        .or(context.softening)
        .unwrap_or_else(|| default_softening(box_size, sel.snapshot.n_particles()));
    let halo_params = halo_params(spec, softening)?;
    let catalogue = select_haloes(&sel, spec, context, &cosmo, &halo_params, progress)?;
    let rho_mean = sel.snapshot.total_mass() / box_size.powi(3);
    let selection = IdIndex::new(&sel.snapshot.ids)?;
    // Further selections of the correlations find haloes of their own: keep everything.
    let keeper = Keeper::new(selection, &sel.snapshot, &catalogue, keep_all)?;
    let select_label = sel.label.clone();
    indices[roles.select] = keeper.cut(&mut sel.snapshot)?;
    snaps[roles.select] = sel;

    // Lagrangian positions and the IC field, from the IC (and Lagrangian) snapshot whole.
    let mut ic = read(roles.ic)?;
    keeper.check_ids(&ic.snapshot, &ic.label, &select_label)?;
    let (lag_source, lag_label) = match roles.lagrangian {
        Some(l) => {
            let lag = read(l)?;
            keeper.check_ids(&lag.snapshot, &lag.label, &select_label)?;
            let index = IdIndex::new(&lag.snapshot.ids)?;
            (Some((lag.snapshot, index)), Some(lag.label))
        }
        None => (None, None),
    };
    let mut lag = LagrangianPositions::new(
        &ic.snapshot,
        lag_source
            .zip(lag_label.as_deref())
            .map(|((snap, index), label)| (Cow::Owned(snap), index, label)),
        &ic.label,
        if spec.snapshots.ic.is_some() {
            IcRole::Named
        } else {
            IcRole::Earliest
        },
    )?;
    warnings.extend(lag.warning().map(str::to_string));
    progress.check()?;

    let a_ic = ic.snapshot.scale_factor;
    let gravity = SelfGravity {
        a_ic,
        softening,
        per_g: 2.0 * cosmo.growth_rate(a_ic) / (3.0 * cosmo.omega_m_at(a_ic) * cosmo.hubble(a_ic)),
    };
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
    let displacement = needs_field.then(|| lag.displacement(&ic.snapshot, progress));
    // Of the IC and Lagrangian snapshots, only the haloes' members from here on: cut before
    // the transform, which needs the most memory.
    indices[roles.ic] = keeper.cut(&mut ic.snapshot)?;
    lag.cut(|snap| keeper.cut(snap))?;
    let ic_field = displacement.map(|d| d.transform(progress));
    progress.check()?;
    let radii = tophat_radii(&ic, &indices[roles.ic], &catalogue, rho_mean)?;
    snaps[roles.ic] = ic;

    // Every other snapshot a role or a correlation selection needs, one at a time: each is
    // whole only until it is cut.
    for s in 0..metas.len() {
        let read_already = s == roles.select || s == roles.ic || Some(s) == roles.lagrangian;
        if read_already || !needed(s) {
            continue;
        }
        let mut other = read(s)?;
        keeper.check_ids(&other.snapshot, &other.label, &select_label)?;
        indices[s] = keeper.cut(&mut other.snapshot)?;
        snaps[s] = other;
        progress.check()?;
    }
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
        metas,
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

/// The top-hat radius of every halo, from its members' IC masses summed in member order, as
/// the per-halo stage sums them.
fn tophat_radii(
    ic: &LabelledSnapshot,
    index: &IdIndex,
    catalogue: &HaloCatalogue,
    rho_mean: f64,
) -> Result<Vec<f64>, AnalysisError> {
    let snap = &ic.snapshot;
    catalogue
        .haloes
        .par_iter()
        .map(|h| {
            let idx = index.indices_of(&h.members, &ic.label)?;
            let mass: f64 = idx.iter().map(|&i| snap.particle_mass(i)).sum();
            Ok(lagrangian_radius(mass, rho_mean))
        })
        .collect()
}
