//! Lagrangian positions q of the particles, verified against the initial conditions, and the
//! linear displacement field S = x_IC − q on a grid for the top-hat method.

use crate::periodic::min_image;
use crate::progress::Progress;
use crate::snapshot::ids::IdIndex;
use crate::snapshot::{LatticeCheck, Snapshot};
use crate::torque::tophat::{DisplacementField, SmoothedDerivatives, TophatEvaluation};

use super::AnalysisError;
use super::document::LagrangianInfo;
use super::spec::{TophatEvaluationSpec, TophatSpec};

/// Below this fraction of IC particles within half a spacing of their q, the Lagrangian
/// positions are refused: the IDs (or the file) do not belong to these initial conditions.
const MIN_FRACTION_NEAR: f64 = crate::snapshot::lattice::DISPLACED_LATTICE_MIN_FRACTION;

enum Source<'a> {
    Lattice(LatticeCheck),
    Snapshot {
        snap: &'a Snapshot,
        index: &'a IdIndex,
        label: String,
        /// (n, half_cell) when the positions are exactly the nodes of an n³ grid.
        grid: Option<(usize, bool)>,
    },
}

pub(super) struct LagrangianPositions<'a> {
    source: Source<'a>,
    ic: &'a Snapshot,
    box_size: f64,
    rms: f64,
    max: f64,
    fraction_near: f64,
}

/// RMS and largest |x − q| over the spacing, and the fraction below half a spacing.
fn displacement_stats(d2: impl Iterator<Item = f64>, spacing: f64) -> (f64, f64, f64) {
    let (mut sum, mut max, mut near, mut n) = (0.0, 0.0f64, 0usize, 0usize);
    for d in d2 {
        sum += d;
        max = max.max(d);
        near += usize::from(d < 0.25 * spacing * spacing);
        n += 1;
    }
    let n = n.max(1) as f64;
    (
        (sum / n).sqrt() / spacing,
        max.sqrt() / spacing,
        near as f64 / n,
    )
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
    pub(super) fn new(
        ic: &'a Snapshot,
        lagrangian: Option<(&'a Snapshot, &'a IdIndex, &str)>,
        ic_label: &str,
    ) -> Result<Self, AnalysisError> {
        let box_size = ic.box_mpc_h;
        let spacing = box_size / (ic.n_particles() as f64).cbrt();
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
                if !check.looks_like_displaced_lattice() {
                    return Err(AnalysisError::Input(format!(
                        "{ic_label:?} is not near the ID lattice: only {:.1} % of particles are \
                         within half a spacing of their ID's site (rms {:.2} spacings, need \
                         {:.0} %): it is not the initial conditions, or the IDs follow another \
                         convention; use a pre-initial snapshot with {{\"kind\": \"snapshot\"}}",
                        100.0 * check.fraction_within_half_spacing,
                        check.rms_displacement_over_spacing,
                        100.0 * MIN_FRACTION_NEAR
                    )));
                }
                Ok(Self {
                    rms: check.rms_displacement_over_spacing,
                    max: check.max_displacement_over_spacing,
                    fraction_near: check.fraction_within_half_spacing,
                    source: Source::Lattice(check),
                    ic,
                    box_size,
                })
            }
            Some((snap, index, label)) => {
                let d2 = ic.ids.iter().zip(&ic.pos).map(|(&id, x)| {
                    // The caller checked that every ID is in every snapshot.
                    let q = index.get(id).map_or(*x, |j| snap.pos[j]);
                    (0..3)
                        .map(|d| min_image(x[d] - q[d], box_size).powi(2))
                        .sum::<f64>()
                });
                let (rms, max, fraction_near) = displacement_stats(d2, spacing);
                if fraction_near < MIN_FRACTION_NEAR {
                    return Err(AnalysisError::Input(format!(
                        "{ic_label:?} is not near the Lagrangian positions of {label:?}: only \
                         {:.1} % of particles are within half a spacing of them (rms {rms:.2} \
                         spacings, need {:.0} %)",
                        100.0 * fraction_near,
                        100.0 * MIN_FRACTION_NEAR
                    )));
                }
                let grid = grid_of(&snap.pos, box_size);
                Ok(Self {
                    source: Source::Snapshot {
                        snap,
                        index,
                        label: label.to_string(),
                        grid,
                    },
                    ic,
                    box_size,
                    rms,
                    max,
                    fraction_near,
                })
            }
        }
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

    fn grid_side(&self) -> usize {
        match &self.source {
            Source::Lattice(c) => c.convention.n_side as usize,
            Source::Snapshot {
                grid: Some((n, _)), ..
            } => *n,
            Source::Snapshot { snap, .. } => {
                ((snap.n_particles() as f64).cbrt().round() as usize).max(2)
            }
        }
    }

    /// The displacement field on the grid, site (i·n + j)·n + k at q = (i, j, k)·L/n + offset,
    /// and that offset (half a cell for cell-centred lattices).
    fn displacement_grid(&self) -> (Vec<[f64; 3]>, usize, f64) {
        let l = self.box_size;
        let ic = self.ic;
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

    /// The IC displacement field S = x − q, transformed once for the top-hat derivatives and
    /// the measured spectrum.
    pub(super) fn displacement_field(&self, progress: &dyn Progress) -> IcField {
        progress.report("tophat_field", 0.0);
        let (disp, n, offset) = self.displacement_grid();
        let field = DisplacementField::new(&disp, n, self.box_size);
        progress.report("tophat_field", 1.0);
        IcField { field, offset }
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
        progress.check()?;
        let shifted: Vec<([f64; 3], f64)> = points
            .iter()
            .map(|(q, r)| (q.map(|c| c - self.offset), *r))
            .collect();
        let evaluation = match tophat.evaluation {
            TophatEvaluationSpec::Auto => TophatEvaluation::Auto,
            TophatEvaluationSpec::Exact => TophatEvaluation::Exact,
            TophatEvaluationSpec::Grid => TophatEvaluation::Grid {
                radius_ratio: tophat.radius_ratio,
            },
        };
        Ok(self
            .field
            .smoothed_many_with(&shifted, evaluation, third, progress)?)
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
            rms_displacement_over_spacing: self.rms,
            max_displacement_over_spacing: self.max,
            fraction_within_half_spacing: self.fraction_near,
            grid: self.grid_side(),
            cic_averaged: cic,
        }
    }
}
