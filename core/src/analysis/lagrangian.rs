//! Lagrangian positions q of the particles, verified against the initial conditions, and the
//! linear displacement field S = x_IC − q on a grid for the top-hat method.

use std::borrow::Cow;
use std::sync::Arc;

use crate::periodic::min_image;
use crate::progress::Progress;
use crate::snapshot::ids::IdIndex;
use crate::snapshot::lattice::{
    DisplacementStats, IC_MAX_CROSSED_FRACTION, IC_MAX_RMS_DISPLACEMENT,
    MAX_UNWRAPPABLE_DISPLACEMENT, crossed_fraction,
};
use crate::snapshot::{LatticeCheck, Snapshot};
use crate::torque::tophat::{
    DisplacementField, SmoothedDerivatives, SmoothingPlan, TophatEvaluation, Window,
};

use super::document::LagrangianInfo;
use super::error::AnalysisError;
use super::spec::{TophatEvaluationSpec, TophatSpec};

enum Source<'a> {
    Lattice(LatticeCheck),
    Snapshot {
        /// The pre-initial snapshot: whole while q is checked and the field made, then only
        /// the particles the haloes need (see [`LagrangianPositions::cut`]).
        snap: Cow<'a, Snapshot>,
        index: Arc<IdIndex>,
        label: String,
        /// (n, half_cell) when the positions are exactly the nodes of an n³ grid.
        grid: Option<(usize, bool)>,
    },
}

pub(super) struct LagrangianPositions<'a> {
    source: Source<'a>,
    box_size: f64,
    /// The side of the displacement grid.
    side: usize,
    stats: DisplacementStats,
    /// Why the displacements deserve a look, when they are unusually large for ICs.
    warning: Option<String>,
}

/// Whether the IC snapshot's role was given by the spec (trusted) or taken as the earliest
/// snapshot (checked to look like initial conditions).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum IcRole {
    Named,
    Earliest,
}

/// The refusal for displacements that cannot be unwrapped, `None` when they can.
/// `cause` says what is likely wrong.
fn ambiguity(stats: &DisplacementStats, what: &str, cause: &str) -> Option<AnalysisError> {
    stats.unwrapping_is_ambiguous().then(|| {
        AnalysisError::Input(format!(
            "{what}: a particle is {:.3} of the box from its Lagrangian position (rms {:.2} \
             spacings), beyond the {MAX_UNWRAPPABLE_DISPLACEMENT} of the box up to which x − q \
             can be unwrapped across the periodic box; {cause}",
            stats.max_over_box(),
            stats.rms_over_spacing,
        ))
    })
}

/// The warning for a trusted IC whose lattice neighbours have crossed (`crossed` of the pairs).
fn crossing_warning(crossed: f64, stats: &DisplacementStats, what: &str) -> Option<String> {
    // NaN (no pairs to count) warns too.
    let linear = crossed < IC_MAX_CROSSED_FRACTION;
    (!linear).then(|| {
        format!(
            "{what}: orbits have crossed between {:.2} % of the pairs of neighbouring lattice \
             particles (rms displacement {:.2} spacings): these do not look like initial \
             conditions, and the linear fields and the proto-haloes' IC quantities are only as \
             good as the ICs are linear",
            100.0 * crossed,
            stats.rms_over_spacing
        )
    })
}

/// The warning for a trusted IC whose displacements are larger than initial conditions have.
fn large_displacement_warning(stats: &DisplacementStats, what: &str) -> Option<String> {
    (!stats.is_usual_for_initial_conditions()).then(|| {
        format!(
            "{what}: the rms displacement is {:.2} spacings, unusually large for initial \
             conditions (below {IC_MAX_RMS_DISPLACEMENT} is usual); the linear fields and \
             the proto-haloes' IC quantities are only as good as the ICs are linear",
            stats.rms_over_spacing
        )
    })
}

/// The grid index of coordinate `c` on nodes (i + shift)·h.
fn node(c: f64, h: f64, shift: f64, n: usize) -> usize {
    ((c / h - shift).round() as i64).rem_euclid(n as i64) as usize
}

/// (n, half_cell) if `pos` are exactly (to 1e-6 of a spacing) the distinct nodes of an n³ grid
/// at (i + s)·L/n, s = 0 or ½: a pre-initial grid, whatever the order of its IDs.
fn grid_of(pos: &[[f64; 3]], box_size: f64) -> Option<(usize, bool)> {
    let n = (pos.len() as f64).cbrt().round() as usize;
    if n < 2 || n * n * n != pos.len() {
        return None;
    }
    let h = box_size / n as f64;
    [false, true]
        .into_iter()
        .find(|&half| {
            let shift = if half { 0.5 } else { 0.0 };
            let on_nodes = pos.iter().all(|q| {
                q.iter().all(|&c| {
                    let u = c / h - shift;
                    (u - u.round()).abs() < 1e-6
                })
            });
            if !on_nodes {
                return false;
            }
            let mut seen = vec![false; pos.len()];
            pos.iter().all(|q| {
                let g = q.map(|c| node(c, h, shift, n));
                let site = (g[0] * n + g[1]) * n + g[2];
                !std::mem::replace(&mut seen[site], true)
            })
        })
        .map(|half| (n, half))
}

impl<'a> LagrangianPositions<'a> {
    /// q from the ID lattice (`lagrangian` = `None`) or from a pre-initial snapshot, checked
    /// against the IC snapshot. Refused: IDs that form no lattice, displacements that cannot
    /// be unwrapped, and (for an IC snapshot only taken as the earliest) an rms displacement
    /// of an evolved state; a named IC or a given q with large displacements gives a warning.
    pub(super) fn new(
        ic: &Snapshot,
        lagrangian: Option<(Cow<'a, Snapshot>, IdIndex, &str)>,
        ic_label: &str,
        role: IcRole,
    ) -> Result<Self, AnalysisError> {
        let box_size = ic.box_mpc_h;
        match lagrangian {
            None => {
                let check = ic.lattice().ok_or_else(|| {
                    let (lo, hi) = (
                        ic.ids.iter().min().copied().unwrap_or(0),
                        ic.ids.iter().max().copied().unwrap_or(0),
                    );
                    AnalysisError::Input(format!(
                        "the IDs of {ic_label:?} do not form a cube lattice ({} particles, IDs \
                         {lo}..={hi}): Lagrangian positions cannot come from the IDs; upload \
                         the pre-initial grid or glass and use {{\"kind\": \"snapshot\"}}",
                        ic.n_particles()
                    ))
                })?;
                let stats = check.displacements();
                let what = format!("{ic_label:?} against its ID lattice");
                let cause = "the IDs follow none of the lattice conventions (x or z slowest, \
                             sites at corners or centres), or this is not an early snapshot; \
                             give the pre-initial positions with {\"lagrangian\": {\"kind\": \
                             \"snapshot\"}}";
                if let Some(e) = ambiguity(&stats, &what, cause) {
                    return Err(e);
                }
                if role == IcRole::Earliest && !check.looks_like_displaced_lattice() {
                    return Err(AnalysisError::Input(format!(
                        "{ic_label:?}, the earliest snapshot, does not look like initial \
                         conditions: orbits have crossed between {:.2} % of the pairs of \
                         neighbouring lattice particles (initial conditions have below \
                         {} %; rms displacement {:.2} spacings); name the IC snapshot with \
                         snapshots.ic to use it anyway, or give the pre-initial positions \
                         with {{\"lagrangian\": {{\"kind\": \"snapshot\"}}}}",
                        100.0 * check.crossed_fraction,
                        100.0 * IC_MAX_CROSSED_FRACTION,
                        stats.rms_over_spacing
                    )));
                }
                Ok(Self {
                    warning: crossing_warning(check.crossed_fraction, &stats, &what)
                        .or_else(|| large_displacement_warning(&stats, &what)),
                    stats,
                    side: check.convention.n_side as usize,
                    source: Source::Lattice(check),
                    box_size,
                })
            }
            Some((snap, index, label)) => {
                let q_snap: &Snapshot = &snap;
                let by_id = &index;
                let d2 = ic.ids.iter().zip(&ic.pos).map(|(&id, x)| {
                    // The caller checked that every ID is in every snapshot.
                    let q = by_id.get(id).map_or(*x, |j| q_snap.pos[j]);
                    (0..3)
                        .map(|d| min_image(x[d] - q[d], box_size).powi(2))
                        .sum::<f64>()
                });
                let stats = DisplacementStats::from_squared(d2, ic.n_particles(), box_size);
                let what = format!("{ic_label:?} against the Lagrangian positions of {label:?}");
                let cause = "these are not the initial conditions of those positions";
                if let Some(e) = ambiguity(&stats, &what, cause) {
                    return Err(e);
                }
                let grid = grid_of(&q_snap.pos, box_size);
                // On a pre-initial grid, crossing is judged as for the lattice; a glass has no
                // neighbours to count, so only its rms is.
                let warning = match grid {
                    Some((n, half_cell)) => {
                        let h = box_size / n as f64;
                        let shift = if half_cell { 0.5 } else { 0.0 };
                        let crossed = crossed_fraction(n, h, || {
                            ic.ids.iter().zip(&ic.pos).filter_map(move |(&id, x)| {
                                let q = q_snap.pos[by_id.get(id)?];
                                let g = q.map(|c| node(c, h, shift, n));
                                let d = [0, 1, 2].map(|c| min_image(x[c] - q[c], box_size));
                                Some(((g[0] * n + g[1]) * n + g[2], d))
                            })
                        });
                        crossing_warning(crossed, &stats, &what)
                            .or_else(|| large_displacement_warning(&stats, &what))
                    }
                    None => large_displacement_warning(&stats, &what),
                };
                let side = match grid {
                    Some((n, _)) => n,
                    None => ((q_snap.n_particles() as f64).cbrt().round() as usize).max(2),
                };
                Ok(Self {
                    source: Source::Snapshot {
                        snap,
                        index: Arc::new(index),
                        label: label.to_string(),
                        grid,
                    },
                    side,
                    box_size,
                    warning,
                    stats,
                })
            }
        }
    }

    /// The warning the document should carry about the displacements, if any.
    pub(super) fn warning(&self) -> Option<&str> {
        self.warning.as_deref()
    }

    /// q of the particles `ids`.
    pub(super) fn positions_of(&self, ids: &[u64]) -> Vec<[f64; 3]> {
        match &self.source {
            Source::Lattice(check) => ids
                .iter()
                .map(|&id| check.lagrangian_position(id, self.box_size))
                .collect(),
            Source::Snapshot { snap, index, .. } => ids
                .iter()
                .map(|&id| index.get(id).map_or([f64::NAN; 3], |j| snap.pos[j]))
                .collect(),
        }
    }

    /// Cuts a pre-initial snapshot with `cut` to the particles whose q the haloes need, once
    /// the field is made; `cut` returns the index of what it kept.
    ///
    /// # Errors
    /// Those of `cut`.
    pub(super) fn cut(
        &mut self,
        cut: impl FnOnce(&mut Snapshot) -> Result<Arc<IdIndex>, AnalysisError>,
    ) -> Result<(), AnalysisError> {
        if let Source::Snapshot { snap, index, .. } = &mut self.source {
            *index = cut(snap.to_mut())?;
        }
        Ok(())
    }

    /// The particles of the pre-initial snapshot held (none for the ID lattice).
    pub(super) fn particles_held(&self) -> usize {
        match &self.source {
            Source::Lattice(_) => 0,
            Source::Snapshot { snap, .. } => snap.n_particles(),
        }
    }

    fn grid_side(&self) -> usize {
        self.side
    }

    /// The displacement field on the grid, site (i·n + j)·n + k at q = (i, j, k)·L/n + offset,
    /// and that offset (half a cell for cell-centred lattices).
    fn displacement_grid(&self, ic: &Snapshot) -> (Vec<[f64; 3]>, usize, f64) {
        let l = self.box_size;
        let n = self.grid_side();
        let h = l / n as f64;
        match &self.source {
            Source::Lattice(check) => {
                let conv = &check.convention;
                let mut disp = vec![[0.0; 3]; n * n * n];
                for (p, &id) in ic.ids.iter().enumerate() {
                    let Some(g) = conv.grid_index(id) else {
                        continue;
                    };
                    let q = conv.lagrangian_position(id, l);
                    let site = ((g[0] as usize) * n + g[1] as usize) * n + g[2] as usize;
                    disp[site] = [0, 1, 2].map(|d| min_image(ic.pos[p][d] - q[d], l));
                }
                let offset = if conv.half_cell { 0.5 * h } else { 0.0 };
                return (disp, n, offset);
            }
            Source::Snapshot {
                snap,
                index,
                grid: Some((_, half_cell)),
                ..
            } => {
                let shift = if *half_cell { 0.5 } else { 0.0 };
                let mut disp = vec![[0.0; 3]; n * n * n];
                for (p, &id) in ic.ids.iter().enumerate() {
                    let Some(j) = index.get(id) else { continue };
                    let q = snap.pos[j];
                    let g = q.map(|c| node(c, h, shift, n));
                    disp[(g[0] * n + g[1]) * n + g[2]] =
                        [0, 1, 2].map(|d| min_image(ic.pos[p][d] - q[d], l));
                }
                return (disp, n, shift * h);
            }
            Source::Snapshot { grid: None, .. } => {}
        }
        // An irregular q (glass): the mass-weighted CIC average of S on an n³ grid.
        let Source::Snapshot { snap, index, .. } = &self.source else {
            unreachable!("lattice sources return above")
        };
        let mut sum = vec![[0.0; 3]; n * n * n];
        let mut weight = vec![0.0; n * n * n];
        for (p, &id) in ic.ids.iter().enumerate() {
            let Some(j) = index.get(id) else { continue };
            let q = snap.pos[j];
            let s = [0, 1, 2].map(|d| min_image(ic.pos[p][d] - q[d], l));
            let m = ic.particle_mass(p);
            let u = q.map(|c| crate::periodic::wrap(c, l) / h);
            let i0 = u.map(|c| c.floor());
            let fr = [0, 1, 2].map(|d| u[d] - i0[d]);
            for corner in 0..8 {
                let mut w = m;
                let mut idx = [0usize; 3];
                for d in 0..3 {
                    let up = (corner >> d) & 1 == 1;
                    w *= if up { fr[d] } else { 1.0 - fr[d] };
                    idx[d] = ((i0[d] as i64 + i64::from(up)).rem_euclid(n as i64)) as usize;
                }
                let site = (idx[0] * n + idx[1]) * n + idx[2];
                weight[site] += w;
                for d in 0..3 {
                    sum[site][d] += w * s[d];
                }
            }
        }
        let disp = sum
            .iter()
            .zip(&weight)
            .map(|(s, &w)| if w > 0.0 { s.map(|c| c / w) } else { [0.0; 3] })
            .collect();
        (disp, n, 0.0)
    }

    /// The IC displacement field S = x − q on its grid, from the IC snapshot whole, to be
    /// transformed by [`DisplacementGrid::transform`] (which needs the snapshot no more).
    pub(super) fn displacement(&self, ic: &Snapshot, progress: &dyn Progress) -> DisplacementGrid {
        progress.report("tophat_field", 0.0);
        let (disp, n, offset) = self.displacement_grid(ic);
        DisplacementGrid {
            disp,
            n,
            offset,
            box_size: self.box_size,
        }
    }
}

/// The IC displacement on the grid, site (i·n + j)·n + k at q = (i, j, k)·L/n + offset.
pub(super) struct DisplacementGrid {
    disp: Vec<[f64; 3]>,
    n: usize,
    offset: f64,
    box_size: f64,
}

impl DisplacementGrid {
    /// The field transformed once, for the top-hat derivatives and the measured spectrum.
    pub(super) fn transform(self, progress: &dyn Progress) -> IcField {
        let field = DisplacementField::new(&self.disp, self.n, self.box_size);
        progress.report("tophat_field", 1.0);
        IcField {
            field,
            offset: self.offset,
        }
    }
}

/// The transformed IC displacement field and the offset of its grid's first site from the
/// origin (half a cell for cell-centred lattices).
pub(super) struct IcField {
    pub(super) field: DisplacementField,
    offset: f64,
}

impl IcField {
    /// Top-hat smoothed derivatives of S at each (q̄, R); the third derivatives only when
    /// `third` (NaN otherwise).
    pub(super) fn smoothed_derivatives(
        &self,
        points: &[([f64; 3], f64)],
        tophat: &TophatSpec,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, AnalysisError> {
        self.smoothed_derivatives_with(points, Window::TopHat, tophat, third, progress)
    }

    /// [`IcField::smoothed_derivatives`] with any window, evaluated as `tophat` says.
    pub(super) fn smoothed_derivatives_with(
        &self,
        points: &[([f64; 3], f64)],
        window: Window,
        tophat: &TophatSpec,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, AnalysisError> {
        let radii: Vec<f64> = points.iter().map(|&(_, r)| r).collect();
        let plan = self.plan(tophat, &radii, window);
        self.smoothed_planned(points, window, plan, third, progress)
    }

    /// How `tophat` evaluates points of these radii (all of them) with `window`: see
    /// [`DisplacementField::plan_window`].
    pub(super) fn plan(&self, tophat: &TophatSpec, radii: &[f64], window: Window) -> SmoothingPlan {
        let evaluation = match tophat.evaluation {
            TophatEvaluationSpec::Auto => TophatEvaluation::Auto,
            TophatEvaluationSpec::Exact => TophatEvaluation::Exact,
            TophatEvaluationSpec::Grid => TophatEvaluation::Grid,
        };
        self.field.plan_window(evaluation, radii, window)
    }

    /// [`IcField::smoothed_derivatives_with`] as `plan` says, so that a subset of the points
    /// the plan was made for gives what the whole set would.
    pub(super) fn smoothed_planned(
        &self,
        points: &[([f64; 3], f64)],
        window: Window,
        plan: SmoothingPlan,
        third: bool,
        progress: &dyn Progress,
    ) -> Result<Vec<SmoothedDerivatives>, AnalysisError> {
        progress.check()?;
        let shifted: Vec<([f64; 3], f64)> = points
            .iter()
            .map(|(q, r)| (q.map(|c| c - self.offset), *r))
            .collect();
        Ok(self
            .field
            .smoothed_planned(&shifted, window, plan, third, progress)?)
    }
}

impl LagrangianPositions<'_> {
    pub(super) fn info(&self) -> LagrangianInfo {
        let (kind, label, convention, cic) = match &self.source {
            Source::Lattice(c) => ("lattice", None, Some(c.convention), false),
            Source::Snapshot { label, grid, .. } => {
                ("snapshot", Some(label.clone()), None, grid.is_none())
            }
        };
        LagrangianInfo {
            kind: kind.into(),
            label,
            convention,
            rms_displacement_over_spacing: self.stats.rms_over_spacing,
            max_displacement_over_spacing: self.stats.max_over_spacing,
            fraction_within_half_spacing: self.stats.fraction_within_half_spacing,
            grid: self.grid_side(),
            cic_averaged: cic,
        }
    }
}
