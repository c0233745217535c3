//! The snapshots' roles (IC, selection, intermediate, Lagrangian), inferred from the scale
//! factors where the spec leaves them out, and the check that every snapshot holds the same
//! particles in the same box.

use crate::snapshot::{ParticleMass, Snapshot, SnapshotMeta};

use super::error::{AnalysisError, input_error};
use super::inputs::LabelledMeta;
use super::spec::{JobSpec, LagrangianSpec};

/// Indices of the snapshots by role.
pub(super) struct Roles {
    pub(super) ic: usize,
    pub(super) select: usize,
    /// Intermediate snapshots in time order.
    pub(super) others: Vec<usize>,
    pub(super) lagrangian: Option<usize>,
}

impl Roles {
    /// Every snapshot but the Lagrangian one in time order, the IC first and the selection
    /// last among those up to it.
    pub(super) fn timeline(&self, snaps: &[LabelledMeta]) -> Vec<usize> {
        let mut timeline: Vec<usize> = vec![self.ic];
        timeline.extend(&self.others);
        timeline.push(self.select);
        timeline.sort_by(|a, b| {
            snaps[*a]
                .meta
                .scale_factor
                .total_cmp(&snaps[*b].meta.scale_factor)
        });
        timeline
    }

    /// The role's name in the result document.
    pub(super) fn name(&self, s: usize) -> &'static str {
        if s == self.ic {
            "ic"
        } else if s == self.select {
            "select"
        } else if Some(s) == self.lagrangian {
            "lagrangian"
        } else {
            "other"
        }
    }
}

/// The nominal redshift of a snapshot: from a `z<number>` label, else the header's to 2 decimals.
pub(super) fn nominal_redshift(label: &str, snap: &SnapshotMeta) -> f64 {
    label
        .strip_prefix('z')
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|z| z.is_finite() && *z > -1.0)
        .unwrap_or((snap.redshift * 100.0).round() / 100.0)
}

/// The roles the spec names, the others inferred from the scale factors.
pub(super) fn resolve_roles(
    snaps: &[LabelledMeta],
    spec: &JobSpec,
) -> Result<Roles, AnalysisError> {
    if snaps.is_empty() {
        return Err(input_error("no snapshots given"));
    }
    for (i, s) in snaps.iter().enumerate() {
        if s.label.is_empty() {
            return Err(input_error(format!("snapshot {i} has an empty label")));
        }
        if snaps[..i].iter().any(|o| o.label == s.label) {
            return Err(input_error(format!("label {:?} is used twice", s.label)));
        }
    }
    let find = |label: &str, field: &str| -> Result<usize, AnalysisError> {
        snaps.iter().position(|s| s.label == label).ok_or_else(|| {
            let known: Vec<&str> = snaps.iter().map(|s| s.label.as_str()).collect();
            input_error(format!(
                "job spec: {field}: no snapshot labelled {label:?} (have {known:?})"
            ))
        })
    };
    let lagrangian = match &spec.lagrangian {
        LagrangianSpec::Lattice {} => None,
        LagrangianSpec::Snapshot { label } => Some(find(label, "lagrangian.label")?),
    };
    let by_time = |a: &usize, b: &usize| {
        snaps[*a]
            .meta
            .scale_factor
            .total_cmp(&snaps[*b].meta.scale_factor)
    };
    let mut candidates: Vec<usize> = (0..snaps.len())
        .filter(|&i| Some(i) != lagrangian)
        .collect();
    candidates.sort_by(by_time);
    let ic = match &spec.snapshots.ic {
        Some(l) => find(l, "snapshots.ic")?,
        None => *candidates
            .first()
            .ok_or_else(|| input_error("no snapshot besides the Lagrangian one"))?,
    };
    let select = match &spec.snapshots.select {
        Some(l) => find(l, "snapshots.select")?,
        None => *candidates.last().unwrap_or(&ic),
    };
    if ic == select {
        return Err(input_error(format!(
            "the IC and selection snapshots are the same ({:?}); give at least two snapshots",
            snaps[ic].label
        )));
    }
    let (a_ic, a_sel) = (snaps[ic].meta.scale_factor, snaps[select].meta.scale_factor);
    if a_ic >= a_sel {
        return Err(input_error(format!(
            "the IC snapshot {:?} (a = {a_ic}) is not earlier than the selection snapshot {:?} \
             (a = {a_sel})",
            snaps[ic].label, snaps[select].label
        )));
    }
    let mut others = match &spec.snapshots.others {
        Some(labels) => labels
            .iter()
            .enumerate()
            .map(|(i, l)| find(l, &format!("snapshots.others[{i}]")))
            .collect::<Result<Vec<_>, _>>()?,
        None => candidates
            .iter()
            .copied()
            .filter(|&i| i != ic && i != select && snaps[i].meta.scale_factor > a_ic)
            .collect(),
    };
    for (k, &o) in others.iter().enumerate() {
        if o == ic || o == select || Some(o) == lagrangian || others[..k].contains(&o) {
            return Err(input_error(format!(
                "job spec: snapshots.others[{k}]: {:?} already has another role",
                snaps[o].label
            )));
        }
        if snaps[o].meta.scale_factor <= a_ic {
            return Err(input_error(format!(
                "job spec: snapshots.others[{k}]: {:?} (a = {}) is not after the IC snapshot",
                snaps[o].label, snaps[o].meta.scale_factor
            )));
        }
    }
    others.sort_by(by_time);
    if let Some(l) = lagrangian
        && (l == ic || l == select)
    {
        return Err(input_error(
            "job spec: lagrangian.label: the Lagrangian snapshot must be a separate one",
        ));
    }
    Ok(Roles {
        ic,
        select,
        others,
        lagrangian,
    })
}

/// Checks from their headers that every snapshot holds as many particles in the same box.
pub(super) fn check_consistent(snaps: &[LabelledMeta], roles: &Roles) -> Result<(), AnalysisError> {
    let reference = &snaps[roles.select];
    for s in snaps {
        let t = &s.meta;
        if !(t.scale_factor.is_finite() && t.scale_factor > 0.0) {
            return Err(input_error(format!(
                "snapshot {:?} has scale factor {}",
                s.label, t.scale_factor
            )));
        }
        let (l0, l1) = (reference.meta.box_mpc_h, t.box_mpc_h);
        if (l0 - l1).abs() > 1e-6 * l0 {
            return Err(input_error(format!(
                "snapshot {:?} has box {l1} Mpc/h but {:?} has {l0} Mpc/h",
                s.label, reference.label
            )));
        }
        if t.n_particles != reference.meta.n_particles {
            return Err(input_error(format!(
                "snapshot {:?} has {} particles but {:?} has {}: the snapshots must hold the \
                 same particles (matched by ID)",
                s.label, t.n_particles, reference.label, reference.meta.n_particles
            )));
        }
    }
    Ok(())
}

/// Checks a snapshot as read against its header: arrays of one length, that of the header's
/// count, and the header's values unchanged since the headers were read.
pub(super) fn check_read(header: &LabelledMeta, t: &Snapshot) -> Result<(), AnalysisError> {
    let n_mass = match &t.mass {
        ParticleMass::Uniform(_) => t.ids.len(),
        ParticleMass::PerParticle(m) => m.len(),
    };
    if t.pos.len() != t.ids.len() || t.vel.len() != t.ids.len() || n_mass != t.ids.len() {
        return Err(input_error(format!(
            "snapshot {:?} has {} positions, {} velocities, {} masses and {} IDs",
            header.label,
            t.pos.len(),
            t.vel.len(),
            n_mass,
            t.ids.len()
        )));
    }
    if t.meta() != header.meta {
        return Err(input_error(format!(
            "snapshot {:?} as read ({:?}) is not what its header said ({:?}): the file changed \
             while the analysis ran",
            header.label,
            t.meta(),
            header.meta
        )));
    }
    Ok(())
}
