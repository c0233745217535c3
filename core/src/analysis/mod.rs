//! The whole analysis of one simulation (§§3–8 of the paper): haloes at the selection snapshot,
//! their proto-haloes, the TTT spin by every shear method, its growth and stopping, every row of
//! Tables 1 and 2 with the histograms, evolution curves and subsamples behind them, and the
//! spin–spin correlations with their alignment models (`correlate.rs`).
//!
//! [`run`] takes snapshots already in memory and a [`JobSpec`], and returns the
//! [`AnalysisResult`] document; it reads no files and keeps no clock.
//!
//! # Growth and stopping
//! The TTT spin predicted at the IC time grows as a²Ḋ (∝ t in Einstein–de Sitter); so does the
//! "ZA" spin, the true IC spin grown linearly. At a later snapshot s it is compared with the
//! true spin there after growth to s (`stopping = "none"`). At the selection snapshot it is
//! also compared after growth until t_stop = min(f · t_x, t_sel) and no longer, with t_x the
//! halo's turn-around time (`t_ta`), its first-axis collapse time (`t_1D`), or the present age
//! t0 for all (`t0`); a halo whose t_x is undefined (δ0 or λ1 too small to ever collapse) grows
//! until t_sel. A fraction given as `"calibrate"` is the one for which the median over haloes of
//! L_model/L_true at selection is exactly 1; it is calibrated per method, and the ZA rows with a
//! stopping rule use the fraction of the first method of the spec (the paper's standard TTT).

mod correlate;
pub mod document;
mod growth;
mod lagrangian;
mod report;
pub mod spec;
mod tables;

use std::collections::BTreeMap;

use rayon::prelude::*;

use crate::alignment::MeasuredSpectrum;
use crate::cosmology::{Cosmology, CosmologyError};
use crate::halo::catalogue::{GroupCatalogue, member_groups};
use crate::halo::fof::{FofParams, LinkingLength};
use crate::halo::unbind::UnbindParams;
use crate::halo::{
    HaloCatalogue, HaloError, HaloParams, SizeCut, default_softening, find_haloes,
    haloes_from_groups,
};
use crate::progress::{Cancelled, Progress};
use crate::snapshot::ids::IdIndex;
use crate::snapshot::{Snapshot, SnapshotError};
use crate::spectrum::PowerSpectrum;
use crate::stats::norm_ratio;
use crate::torque::protohalo::{
    ProtoHalo, centred, phase_space_offsets, self_gravity_velocity, true_spin,
};
use crate::torque::tensors::{
    Mat3, fit_symmetric_deformation, spin_second_order, spin_third_order,
};
use crate::torque::tophat::{SmoothedDerivatives, Window, symmetric_eigenvalues};

pub use document::AnalysisResult;
use document::{
    CorrelationSet, Correlations, CosmologyInfo, HaloRecord, InputInfo, Provenance, SnapshotInfo,
    StoppingResult,
};
use growth::GrowthClock;
use spec::{
    CosmologySpec, Fraction, HEADER_COSMOLOGY_RTOL, HaloSource, HeaderCosmology, JobSpec,
    LagrangianSpec, SelectionSpec, ShearMethod, StoppingRule,
};

/// A snapshot and the user's label for it.
#[derive(Debug, Clone)]
pub struct LabelledSnapshot {
    /// Label (e.g. `z50`); labels of the form `z<number>` also give the rows' nominal redshift.
    pub label: String,
    /// The particles, in internal units.
    pub snapshot: Snapshot,
}

/// A simulation code's own halo catalogue and the user's label for it.
#[derive(Debug, Clone)]
pub struct LabelledCatalogue {
    /// Label, which `haloes.label` names.
    pub label: String,
    /// The catalogue, in its file units.
    pub catalogue: GroupCatalogue,
    /// Its length unit in Mpc/h: that of the snapshot it indexes, written by the same code.
    pub length_unit_mpc_h: f64,
}

/// What the caller knows beyond the snapshots.
#[derive(Debug, Clone, Default)]
pub struct RunContext {
    /// The simulation's softening from its metadata (comoving Mpc/h), used when the spec has none.
    pub softening: Option<f64>,
    /// Version string recorded in the provenance.
    pub code_version: String,
    /// Identity of the input files, by label.
    pub inputs: Vec<InputInfo>,
    /// The simulation's linear spectrum at z = 0 from its metadata, for the correlation
    /// models when the spec gives none.
    pub spectrum: Option<crate::spectrum::PowerSpectrum>,
    /// Halo catalogues, for `haloes.source = "catalogue"`.
    pub catalogues: Vec<LabelledCatalogue>,
}

/// Why an analysis could not run.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// The spec is invalid.
    #[error(transparent)]
    Spec(#[from] spec::SpecError),
    /// The snapshots do not fit the spec or each other; the message says which and why.
    #[error("{0}")]
    Input(String),
    /// A snapshot is inconsistent in itself.
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    /// Halo finding failed.
    #[error(transparent)]
    Halo(#[from] HaloError),
    /// The cosmology is invalid.
    #[error(transparent)]
    Cosmology(#[from] CosmologyError),
    /// Cancelled through the progress handle.
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

fn input_error(msg: impl Into<String>) -> AnalysisError {
    AnalysisError::Input(msg.into())
}

/// Indices of the snapshots by role.
struct Roles {
    ic: usize,
    select: usize,
    /// Intermediate snapshots in time order.
    others: Vec<usize>,
    lagrangian: Option<usize>,
}

/// The nominal redshift of a snapshot: from a `z<number>` label, else the header's to 2 decimals.
fn nominal_redshift(label: &str, snap: &Snapshot) -> f64 {
    label
        .strip_prefix('z')
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|z| z.is_finite() && *z > -1.0)
        .unwrap_or((snap.redshift * 100.0).round() / 100.0)
}

fn resolve_roles(snaps: &[LabelledSnapshot], spec: &JobSpec) -> Result<Roles, AnalysisError> {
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
            .snapshot
            .scale_factor
            .total_cmp(&snaps[*b].snapshot.scale_factor)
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
    let (a_ic, a_sel) = (
        snaps[ic].snapshot.scale_factor,
        snaps[select].snapshot.scale_factor,
    );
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
            .filter(|&i| i != ic && i != select && snaps[i].snapshot.scale_factor > a_ic)
            .collect(),
    };
    for (k, &o) in others.iter().enumerate() {
        if o == ic || o == select || Some(o) == lagrangian || others[..k].contains(&o) {
            return Err(input_error(format!(
                "job spec: snapshots.others[{k}]: {:?} already has another role",
                snaps[o].label
            )));
        }
        if snaps[o].snapshot.scale_factor <= a_ic {
            return Err(input_error(format!(
                "job spec: snapshots.others[{k}]: {:?} (a = {}) is not after the IC snapshot",
                snaps[o].label, snaps[o].snapshot.scale_factor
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

/// Checks that every snapshot holds the same particles in the same box.
fn check_consistent(snaps: &[LabelledSnapshot], roles: &Roles) -> Result<(), AnalysisError> {
    let reference = &snaps[roles.select];
    for s in snaps {
        let t = &s.snapshot;
        let n_mass = match &t.mass {
            crate::snapshot::ParticleMass::Uniform(_) => t.ids.len(),
            crate::snapshot::ParticleMass::PerParticle(m) => m.len(),
        };
        if t.pos.len() != t.ids.len() || t.vel.len() != t.ids.len() || n_mass != t.ids.len() {
            return Err(input_error(format!(
                "snapshot {:?} has {} positions, {} velocities, {} masses and {} IDs",
                s.label,
                t.pos.len(),
                t.vel.len(),
                n_mass,
                t.ids.len()
            )));
        }
        if !(t.scale_factor.is_finite() && t.scale_factor > 0.0) {
            return Err(input_error(format!(
                "snapshot {:?} has scale factor {}",
                s.label, t.scale_factor
            )));
        }
        let (l0, l1) = (reference.snapshot.box_mpc_h, s.snapshot.box_mpc_h);
        if (l0 - l1).abs() > 1e-6 * l0 {
            return Err(input_error(format!(
                "snapshot {:?} has box {l1} Mpc/h but {:?} has {l0} Mpc/h",
                s.label, reference.label
            )));
        }
        if s.snapshot.n_particles() != reference.snapshot.n_particles() {
            return Err(input_error(format!(
                "snapshot {:?} has {} particles but {:?} has {}: the snapshots must hold the \
                 same particles (matched by ID)",
                s.label,
                s.snapshot.n_particles(),
                reference.label,
                reference.snapshot.n_particles()
            )));
        }
    }
    Ok(())
}

fn cosmology_of(
    snaps: &[LabelledSnapshot],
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
    let ic = &snaps[roles.ic].snapshot;
    for s in snaps {
        let t = &s.snapshot;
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
/// [`spec::HEADER_COSMOLOGY_RTOL`] in any parameter, naming every value that differs. A header
/// without one (Omega0 = 0, as non-cosmological runs write, or h = 0) is not compared.
fn check_header_cosmology(
    stated: &CosmologySpec,
    snap: &LabelledSnapshot,
) -> Result<(), AnalysisError> {
    let t = &snap.snapshot;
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

/// Per-halo quantities that do not need the top-hat field.
struct ProtoRecord {
    proto: ProtoHalo,
    mass: f64,
    /// Centre of mass and true spin per snapshot index.
    x: Vec<[f64; 3]>,
    l_true: Vec<[f64; 3]>,
    /// The fitted deformation tensors (eq. 13), total and external.
    d_fit_total: Option<Mat3>,
    d_fit_external: Option<Mat3>,
}

/// The IC-time model spins of one halo by method, and the top-hat extras.
#[derive(Default, Clone)]
struct ModelSpins {
    by_method: Vec<Option<[f64; 3]>>,
    /// The deformation (shear) tensor each method used, for the spin–shear alignment.
    shear: Vec<Option<Mat3>>,
    third: Option<[f64; 3]>,
    delta0: Option<f64>,
    lambda1: Option<f64>,
    t_ta: Option<f64>,
    t_1d: Option<f64>,
}

impl ModelSpins {
    /// The halo's t_x of a stopping rule, over t0; `None` if it never collapses.
    fn stopping_time(&self, rule: StoppingRule) -> Option<f64> {
        match rule {
            StoppingRule::Turnaround => self.t_ta,
            StoppingRule::FirstAxis => self.t_1d,
            StoppingRule::Fixed => Some(1.0),
        }
    }
}

/// What the per-halo computations share.
struct HaloContext<'a> {
    snaps: &'a [LabelledSnapshot],
    indices: &'a [IdIndex],
    lag: &'a lagrangian::LagrangianPositions<'a>,
    ic: usize,
    box_size: f64,
    a_ic: f64,
    softening: f64,
    per_g: f64,
    want_fit_total: bool,
    want_fit_external: bool,
}

impl HaloContext<'_> {
    /// One [`ProtoRecord`] per halo (given by its member IDs), with centres and true spins at
    /// the snapshots `at_snaps` (which must include the IC one), in parallel.
    fn proto_records(
        &self,
        haloes: &[&[u64]],
        at_snaps: &[usize],
        stage: &str,
        progress: &dyn Progress,
    ) -> Result<Vec<ProtoRecord>, AnalysisError> {
        progress.report(stage, 0.0);
        let done = std::sync::atomic::AtomicUsize::new(0);
        let n = haloes.len();
        haloes
            .par_iter()
            .map(|members| {
                progress.check()?;
                let record = self.proto_record(members, at_snaps)?;
                let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                if k.is_multiple_of(64) || k == n {
                    progress.report(stage, k as f64 / n as f64);
                }
                Ok(record)
            })
            .collect()
    }

    fn proto_record(
        &self,
        members: &[u64],
        at_snaps: &[usize],
    ) -> Result<ProtoRecord, AnalysisError> {
        let (snaps, box_size, a_ic) = (self.snaps, self.box_size, self.a_ic);
        let ic = &snaps[self.ic].snapshot;
        let index_at = |s: usize| self.indices[s].indices_of(members, &snaps[s].label);
        let ic_idx = index_at(self.ic)?;
        let mass: Vec<f64> = ic_idx.iter().map(|&i| ic.particle_mass(i)).collect();
        let q = self.lag.positions_of(members);
        let proto = ProtoHalo::new(&q, &mass, box_size);
        let mut x = vec![[0.0; 3]; snaps.len()];
        let mut l_true = vec![[0.0; 3]; snaps.len()];
        for &s in at_snaps {
            let snap = &snaps[s].snapshot;
            let other;
            let idx: &[usize] = if s == self.ic {
                &ic_idx
            } else {
                other = index_at(s)?;
                &other
            };
            let pos: Vec<[f64; 3]> = idx.iter().map(|&i| snap.pos[i]).collect();
            let vel: Vec<[f64; 3]> = idx.iter().map(|&i| snap.vel[i]).collect();
            let (mean, _) = centred(&pos, &mass, box_size);
            x[s] = mean.map(|c| crate::periodic::wrap(c, box_size));
            l_true[s] = true_spin(&pos, &vel, &mass, snap.scale_factor, box_size);
        }
        let (mut d_fit_total, mut d_fit_external) = (None, None);
        if self.want_fit_total || self.want_fit_external {
            let pos: Vec<[f64; 3]> = ic_idx.iter().map(|&i| ic.pos[i]).collect();
            let vel: Vec<[f64; 3]> = ic_idx.iter().map(|&i| ic.vel[i]).collect();
            // Eq. 13 relates the velocities to the particles' actual IC offsets x′.
            let (x_rel, v_rel) = phase_space_offsets(&pos, &vel, &mass, box_size);
            if self.want_fit_total {
                d_fit_total = fit_symmetric_deformation(&x_rel, &v_rel, &mass);
            }
            if self.want_fit_external {
                // The paper's recipe: the self-induced velocity at x minus at q.
                let v_x = self_gravity_velocity(&x_rel, &mass, a_ic, self.softening, self.per_g);
                let v_q =
                    self_gravity_velocity(&proto.q_rel, &mass, a_ic, self.softening, self.per_g);
                let v_ext: Vec<[f64; 3]> = v_rel
                    .iter()
                    .zip(v_x.iter().zip(&v_q))
                    .map(|(v, (sx, sq))| [0, 1, 2].map(|d| v[d] - (sx[d] - sq[d])))
                    .collect();
                d_fit_external = fit_symmetric_deformation(&x_rel, &v_ext, &mass);
            }
        }
        Ok(ProtoRecord {
            proto,
            mass: mass.iter().sum(),
            x,
            l_true,
            d_fit_total,
            d_fit_external,
        })
    }
}

/// What turns a proto-halo and its smoothed derivatives into model spins.
struct ModelContext<'a> {
    cosmo: &'a Cosmology,
    a_ic: f64,
    methods: &'a [ShearMethod],
    third_order: bool,
}

impl ModelContext<'_> {
    /// The model spins from the proto-halo and its top-hat `smoothed` derivatives, and δ0, λ1
    /// and the stopping times from the displacement gradient `collapse` of the spec's
    /// [`spec::CollapseSpec`].
    fn spins(
        &self,
        p: &ProtoRecord,
        smoothed: Option<&SmoothedDerivatives>,
        collapse: Option<&Mat3>,
    ) -> ModelSpins {
        let (cosmo, a_ic) = (self.cosmo, self.a_ic);
        let vel_per_disp = a_ic * cosmo.hubble(a_ic) * cosmo.growth_rate(a_ic);
        let d_ic = cosmo.growth(a_ic);
        let mut m = ModelSpins::default();
        let mut d_tophat = None;
        if let Some(grad) = collapse {
            let trace = grad[0][0] + grad[1][1] + grad[2][2];
            let minus = grad.map(|row| row.map(|v| -v));
            let delta0 = -trace / d_ic;
            let lambda1 = symmetric_eigenvalues(&minus)[0] / d_ic;
            m.delta0 = Some(delta0);
            m.lambda1 = Some(lambda1);
            m.t_ta = cosmo
                .turnaround_scale_factor(delta0)
                .map(|a| cosmo.time_over_t0(a))
                .filter(|t| t.is_finite());
            m.t_1d = (lambda1 > 0.0)
                .then(|| cosmo.scale_factor_at_growth(1.0 / lambda1))
                .filter(|a| a.is_finite() && *a > 0.0)
                .map(|a| cosmo.time_over_t0(a))
                .filter(|t| t.is_finite());
        }
        if let Some(sm) = smoothed {
            let grad = &sm.gradient;
            if self.methods.contains(&ShearMethod::Tophat) {
                let d = grad.map(|row| row.map(|v| vel_per_disp * v));
                let d3 = sm
                    .hessian
                    .map(|t| t.map(|row| row.map(|v| vel_per_disp * v)));
                m.third = self
                    .third_order
                    .then(|| spin_third_order(a_ic, &d3, &p.proto.third_moment));
                d_tophat = Some(d);
            }
        }
        m.shear = self
            .methods
            .iter()
            .map(|method| match method {
                ShearMethod::Tophat => d_tophat,
                ShearMethod::FitTotal => p.d_fit_total,
                ShearMethod::FitExternal => p.d_fit_external,
            })
            .collect();
        m.by_method = m
            .shear
            .iter()
            .map(|d| d.map(|d| spin_second_order(a_ic, &d, &p.proto.inertia)))
            .collect();
        m
    }
}

/// A further halo selection for the correlations (Fig. 12): haloes found at its own snapshot
/// with its own size cut, with the TTT spins of one method.
struct ExtraSelection<'a> {
    spec: &'a JobSpec,
    selection: &'a SelectionSpec,
    index: usize,
    roles: &'a Roles,
    halo_params: &'a HaloParams,
    cosmo: &'a Cosmology,
    haloes: &'a HaloContext<'a>,
    models: &'a ModelContext<'a>,
    ic_field: &'a lagrangian::IcField,
    ttt_method: ShearMethod,
    rho_mean: f64,
}

impl ExtraSelection<'_> {
    /// The set, or `None` (with a warning) when no halo passes the cut.
    fn run(
        &self,
        common: &correlate::Common,
        warnings: &mut Vec<String>,
        progress: &dyn Progress,
    ) -> Result<Option<CorrelationSet>, AnalysisError> {
        let sel = self.selection;
        let snaps = self.haloes.snaps;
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
        if Some(at) == self.roles.lagrangian {
            return Err(input_error(format!(
                "{field}.snapshot: {:?} holds the Lagrangian positions, not haloes",
                sel.snapshot
            )));
        }
        let min_group = self.spec.haloes.min_group.min(sel.min_particles + 1).max(2);
        let params = HaloParams {
            fof: FofParams::new(
                LinkingLength::Relative(self.spec.haloes.linking_length),
                min_group,
            )
            .map_err(HaloError::from)?,
            unbind: self.halo_params.unbind,
            cut: SizeCut {
                min_exclusive: sel.min_particles,
                max_inclusive: sel.max_particles,
            },
        };
        let catalogue = find_haloes(&snaps[at].snapshot, self.cosmo, &params, progress)?;
        progress.check()?;
        if catalogue.haloes.is_empty() {
            warnings.push(format!(
                "{field}: no halo at {:?} has {} < N ≤ {:?}; the selection is left out",
                sel.snapshot, sel.min_particles, sel.max_particles
            ));
            return Ok(None);
        }
        let method = self.ttt_method;
        let context = HaloContext {
            want_fit_total: method == ShearMethod::FitTotal,
            want_fit_external: method == ShearMethod::FitExternal,
            ..*self.haloes
        };
        let members: Vec<&[u64]> = catalogue.haloes.iter().map(|h| &h.members[..]).collect();
        let mut at_snaps = vec![self.roles.ic];
        if at != self.roles.ic {
            at_snaps.push(at);
        }
        let protos = context.proto_records(&members, &at_snaps, "selection_haloes", progress)?;
        let smoothed = if method == ShearMethod::Tophat {
            let points: Vec<([f64; 3], f64)> = protos
                .iter()
                .map(|p| (p.proto.q_bar, lagrangian_radius(p.mass, self.rho_mean)))
                .collect();
            Some(
                self.ic_field
                    .smoothed_derivatives(&points, &self.spec.tophat, false, progress)?,
            )
        } else {
            None
        };
        let only = [method];
        let model_context = ModelContext {
            methods: &only,
            third_order: false,
            ..*self.models
        };
        let models: Vec<ModelSpins> = protos
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let sm = smoothed.as_ref().map(|v| &v[i]);
                model_context.spins(p, sm, sm.map(|s| &s.gradient))
            })
            .collect();
        Ok(Some(common.set(&correlate::Selection {
            label: &snaps[at].label,
            figure: "12",
            min_particles: sel.min_particles,
            max_particles: sel.max_particles,
            at,
            protos: &protos,
            models: &models,
            methods: vec![(method, 0)],
        })))
    }
}

/// The top-hat radius of a mass at the mean density: (4π/3) ρ̄ R³ = M.
fn lagrangian_radius(mass: f64, rho_mean: f64) -> f64 {
    (3.0 * mass / (4.0 * std::f64::consts::PI * rho_mean)).cbrt()
}

fn add(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// The check [`run`] makes of the Lagrangian positions, alone: q from the ID lattice of `ic`
/// (`lagrangian` = `None`) or from a pre-initial snapshot with the same IDs, judged as for an
/// IC snapshot the spec names (`ic_named`) or one taken as the earliest. Returns how q was
/// obtained and the warning the document would carry.
///
/// # Errors
/// IDs missing from the pre-initial snapshot or forming no lattice, displacements that cannot
/// be unwrapped across the box, or an earliest snapshot that does not look like ICs.
pub fn check_lagrangian(
    ic: &LabelledSnapshot,
    lagrangian: Option<&LabelledSnapshot>,
    ic_named: bool,
) -> Result<(document::LagrangianInfo, Option<String>), AnalysisError> {
    let index = lagrangian
        .map(|l| {
            let index = IdIndex::new(&l.snapshot.ids)?;
            index.indices_of(&ic.snapshot.ids, &format!("{:?}", l.label))?;
            Ok::<_, AnalysisError>(index)
        })
        .transpose()?;
    let lag = lagrangian::LagrangianPositions::new(
        &ic.snapshot,
        lagrangian
            .zip(index.as_ref())
            .map(|(l, i)| (&l.snapshot, i, l.label.as_str())),
        &ic.label,
        if ic_named {
            lagrangian::IcRole::Named
        } else {
            lagrangian::IcRole::Earliest
        },
    )?;
    Ok((lag.info(), lag.warning().map(str::to_string)))
}

/// Runs the analysis. `snaps` must hold every snapshot the spec names (labels unique); roles
/// left out of the spec are inferred from the scale factors.
///
/// # Errors
/// An invalid spec, snapshots that do not match (labels, particles, IDs, box), ICs whose IDs
/// do not give Lagrangian positions, halo-finding errors, or cancellation.
pub fn run(
    snaps: &[LabelledSnapshot],
    spec: &JobSpec,
    context: &RunContext,
    progress: &dyn Progress,
) -> Result<AnalysisResult, AnalysisError> {
    spec.validate()?;
    let roles = resolve_roles(snaps, spec)?;
    check_consistent(snaps, &roles)?;
    let (cosmo, cosmo_source) = cosmology_of(snaps, &roles, spec)?;
    let mut warnings = Vec::new();
    let ic = &snaps[roles.ic].snapshot;
    let sel = &snaps[roles.select].snapshot;
    let box_size = sel.box_mpc_h;
    let n_part = sel.n_particles();

    // Every snapshot in time order, the IC first and the selection last among those up to it.
    let mut timeline: Vec<usize> = vec![roles.ic];
    timeline.extend(&roles.others);
    timeline.push(roles.select);
    timeline.sort_by(|a, b| {
        snaps[*a]
            .snapshot
            .scale_factor
            .total_cmp(&snaps[*b].snapshot.scale_factor)
    });

    // Halo finding at the selection snapshot.
    let softening = spec
        .haloes
        .softening
        .or(context.softening)
        .unwrap_or_else(|| default_softening(box_size, n_part));
    let halo_params = HaloParams {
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
    };
    let catalogue: HaloCatalogue = match spec.haloes.source {
        HaloSource::Fof => find_haloes(sel, &cosmo, &halo_params, progress)?,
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
                    snaps[roles.select].label
                ))
            })?;
            progress.report("catalogue", 1.0);
            haloes_from_groups(
                sel,
                &groups.groups,
                &groups.numbers,
                &cosmo,
                &halo_params,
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
            snaps[roles.select].label,
            catalogue.summary.n_fof_groups
        )));
    }

    // Particle matching: every snapshot must hold every ID of the selection snapshot.
    progress.report("match", 0.0);
    let indices: Vec<IdIndex> = snaps
        .par_iter()
        .map(|s| IdIndex::new(&s.snapshot.ids))
        .collect::<Result<_, _>>()?;
    for (s, index) in snaps.iter().zip(&indices) {
        if let Some(missing) = sel.ids.iter().find(|&&id| index.get(id).is_none()) {
            return Err(input_error(format!(
                "particle ID {missing} of {:?} is not in {:?}: the snapshots must hold the \
                 same particle IDs",
                snaps[roles.select].label, s.label
            )));
        }
    }
    progress.report("match", 1.0);

    // Lagrangian positions and the top-hat displacement field.
    let lag = lagrangian::LagrangianPositions::new(
        ic,
        roles
            .lagrangian
            .map(|l| (&snaps[l].snapshot, &indices[l], snaps[l].label.as_str())),
        &snaps[roles.ic].label,
        if spec.snapshots.ic.is_some() {
            lagrangian::IcRole::Named
        } else {
            lagrangian::IcRole::Earliest
        },
    )?;
    warnings.extend(lag.warning().map(str::to_string));
    progress.check()?;

    let a_ic = ic.scale_factor;
    let per_g = 2.0 * cosmo.growth_rate(a_ic) / (3.0 * cosmo.omega_m_at(a_ic) * cosmo.hubble(a_ic));
    let methods = &spec.shear_methods;
    let want_fit_total = methods.contains(&ShearMethod::FitTotal);
    let want_fit_external = methods.contains(&ShearMethod::FitExternal);

    // Proto-haloes: tensors, true spins at every snapshot, the fits.
    let context_h = HaloContext {
        snaps,
        indices: &indices,
        lag: &lag,
        ic: roles.ic,
        box_size,
        a_ic,
        softening,
        per_g,
        want_fit_total,
        want_fit_external,
    };
    let members: Vec<&[u64]> = catalogue.haloes.iter().map(|h| &h.members[..]).collect();
    let protos = context_h.proto_records(&members, &timeline, "proto_haloes", progress)?;
    // Top-hat: one transform of the displacement field, derivatives at every q̄ and R.
    let rho_mean = sel.total_mass() / box_size.powi(3);
    let radii: Vec<f64> = protos
        .iter()
        .map(|p| lagrangian_radius(p.mass, rho_mean))
        .collect();
    let want_tophat = methods.contains(&ShearMethod::Tophat);
    let needs_collapse = spec.stopping.iter().any(|s| s.rule != StoppingRule::Fixed);
    // The paper's δ0 and λ1 are those of the top-hat shear's own smoothing.
    let collapse_is_tophat = spec.collapse == spec::CollapseSpec::default();
    let needs_smoothing = want_tophat || (needs_collapse && collapse_is_tophat);
    // The correlations' measured spectrum needs the field even without top-hat smoothing.
    let needs_field = needs_smoothing || spec.correlations.is_some();
    let ic_field = needs_field.then(|| lag.displacement_field(progress));
    progress.check()?;
    let smoothed: Option<Vec<SmoothedDerivatives>> = match (&ic_field, needs_smoothing) {
        (Some(f), true) => {
            let points: Vec<([f64; 3], f64)> = protos
                .iter()
                .zip(&radii)
                .map(|(p, &r)| (p.proto.q_bar, r))
                .collect();
            let third = want_tophat && spec.third_order;
            Some(f.smoothed_derivatives(&points, &spec.tophat, third, progress)?)
        }
        _ => None,
    };

    let collapse: Vec<Option<Mat3>> = match (&ic_field, needs_collapse) {
        (Some(_), true) if collapse_is_tophat => smoothed
            .as_ref()
            .map(|v| v.iter().map(|s| Some(s.gradient)).collect())
            .unwrap_or_else(|| vec![None; protos.len()]),
        (Some(f), true) => {
            let window = match spec.collapse.window {
                spec::CollapseWindow::Tophat => Window::TopHat,
                spec::CollapseWindow::Gaussian => Window::Gaussian,
            };
            let points: Vec<([f64; 3], f64)> = protos
                .iter()
                .zip(&radii)
                .zip(&catalogue.haloes)
                .map(|((p, &r), h)| {
                    // The FoF group's mass: its members at the bound set's mean mass.
                    let r = match spec.collapse.mass {
                        spec::CollapseMass::Bound => r,
                        spec::CollapseMass::Fof => {
                            r * (h.n_fof as f64 / h.n_bound.max(1) as f64).cbrt()
                        }
                    };
                    (p.proto.q_bar, window.radius_of_equal_mass(r))
                })
                .collect();
            f.smoothed_derivatives_with(&points, window, &spec.tophat, false, progress)?
                .iter()
                .map(|s| Some(s.gradient))
                .collect()
        }
        _ => vec![None; protos.len()],
    };

    let model_context = ModelContext {
        cosmo: &cosmo,
        a_ic,
        methods,
        third_order: spec.third_order,
    };
    let models: Vec<ModelSpins> = protos
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let sm = smoothed.as_ref().map(|v| &v[i]);
            model_context.spins(p, sm, collapse[i].as_ref())
        })
        .collect();
    for (k, method) in methods.iter().enumerate() {
        let missing = models.iter().filter(|m| m.by_method[k].is_none()).count();
        if missing > 0 {
            warnings.push(format!(
                "{}: {missing} haloes have no prediction (their particles do not span three \
                 dimensions) and are left out of its rows",
                method.name()
            ));
        }
    }

    // Times and growth.
    let clock = GrowthClock::new(&cosmo, a_ic, sel.scale_factor);
    let t_sel = clock.t_over_t0(sel.scale_factor);

    // Stopping fractions: given, or calibrated per method and rule.
    progress.report("stopping", 0.0);
    let l_sel: Vec<[f64; 3]> = protos.iter().map(|p| p.l_true[roles.select]).collect();
    let mut stopping = Vec::new();
    for rule in &spec.stopping {
        let t_x: Vec<Option<f64>> = models.iter().map(|m| m.stopping_time(rule.rule)).collect();
        for (k, method) in methods.iter().enumerate() {
            let amp: Vec<Option<f64>> = models
                .iter()
                .zip(&l_sel)
                .map(|(m, ls)| m.by_method[k].map(|l| norm_ratio(&l, ls)))
                .collect();
            let (fraction, calibrated) = match rule.fraction {
                Fraction::Value(f) => (Some(f), false),
                Fraction::Calibrate => (growth::calibrate(&clock, &amp, &t_x, t_sel), true),
            };
            if fraction.is_none() {
                warnings.push(format!(
                    "{} with {}: no stopping fraction brings the median of L_model/L_true at \
                     {:?} to 1 (growth until then stays below it); its rows are left out",
                    method.name(),
                    rule.rule.row_name(),
                    snaps[roles.select].label
                ));
            }
            let n_until_selection = match fraction {
                Some(f) => t_x
                    .iter()
                    .filter(|t| t.is_none_or(|t| f * t >= t_sel))
                    .count(),
                None => 0,
            };
            stopping.push(StoppingResult {
                rule: rule.rule.row_name().into(),
                method: method.name().into(),
                fraction,
                calibrated,
                z_stop: match (rule.rule, fraction) {
                    (StoppingRule::Fixed, Some(f)) => Some(clock.redshift_at(f)),
                    _ => None,
                },
                n_until_selection,
            });
        }
    }
    progress.report("stopping", 1.0);

    // Tables, histograms, evolution, subsamples.
    progress.report("statistics", 0.0);
    let info: Vec<SnapshotInfo> = timeline
        .iter()
        .copied()
        .chain(roles.lagrangian)
        .map(|s| {
            let snap = &snaps[s].snapshot;
            SnapshotInfo {
                label: snaps[s].label.clone(),
                role: if s == roles.ic {
                    "ic"
                } else if s == roles.select {
                    "select"
                } else if Some(s) == roles.lagrangian {
                    "lagrangian"
                } else {
                    "other"
                }
                .into(),
                z: nominal_redshift(&snaps[s].label, snap),
                z_header: snap.redshift,
                scale_factor: snap.scale_factor,
                t_over_t0: cosmo.time_over_t0(snap.scale_factor),
                n_particles: snap.n_particles(),
            }
        })
        .collect();
    let inputs = tables::Inputs {
        snaps,
        roles: &roles,
        timeline: &timeline,
        spec,
        protos: &protos,
        models: &models,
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

    // Per-halo records.
    let method_names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
    let haloes: Vec<HaloRecord> = catalogue
        .haloes
        .iter()
        .zip(protos.iter().zip(&models))
        .enumerate()
        .map(|(i, (h, (p, m)))| {
            let by_label = |v: &[[f64; 3]]| -> BTreeMap<String, [f64; 3]> {
                timeline
                    .iter()
                    .map(|&s| (snaps[s].label.clone(), v[s]))
                    .collect()
            };
            let l_model: BTreeMap<String, [f64; 3]> = method_names
                .iter()
                .zip(&m.by_method)
                .filter_map(|(name, l)| Some(((*name).to_string(), (*l)?)))
                .collect();
            // The per-halo ratios and angles are the table series' own values.
            let mut ratio_ic = BTreeMap::new();
            let mut angle_ic = BTreeMap::new();
            let mut ratio_select: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
            for s in &series {
                let k = &s.key;
                let (ratio, angle) = (s.amplitude[i], s.angle[i]);
                if s.at_ic {
                    if ratio.is_finite() {
                        ratio_ic.insert(k.method.clone(), ratio);
                    }
                    if angle.is_finite() {
                        angle_ic.insert(k.method.clone(), angle);
                    }
                } else if let Some(rule) = &k.stopping
                    && k.comparison == "TTT/NB"
                    && rule != "none"
                    && ratio.is_finite()
                {
                    ratio_select
                        .entry(k.method.clone())
                        .or_default()
                        .insert(rule.clone(), ratio);
                }
            }
            HaloRecord {
                id: h.id,
                n_fof: h.n_fof,
                n_bound: h.n_bound,
                mass: p.mass,
                tophat_radius: radii[i],
                q_bar: p.proto.q_bar,
                x: by_label(&p.x),
                l_true: by_label(&p.l_true),
                l_model,
                l_third: m.third,
                delta0: m.delta0,
                lambda1: m.lambda1,
                t_ta_over_t0: m.t_ta,
                t_1d_over_t0: m.t_1d,
                ratio_ic,
                angle_ic_deg: angle_ic,
                ratio_select,
            }
        })
        .collect();

    // Spin–spin correlations and the alignment models (§§7–8).
    let correlations = match &spec.correlations {
        None => None,
        Some(cspec) => {
            progress.report("correlations", 0.0);
            if cspec.bins.r_max > 0.5 * box_size {
                warnings.push(format!(
                    "correlations: bins beyond half the box ({:.2} Mpc/h) hold only the pairs \
                     of the nearest periodic image, an incomplete shell",
                    0.5 * box_size
                ));
            }
            let ic_field = ic_field.as_ref().expect("built when correlations are on");
            let analytic = match cspec.spectrum {
                Some(p) => Some((
                    PowerSpectrum::normalized(p.transfer, p.gamma, p.n, p.sigma8)
                        .map_err(|e| input_error(format!("correlations.spectrum: {e}")))?,
                    "spec",
                )),
                None => context.spectrum.map(|p| (p, "metadata")),
            };
            let d_ic = cosmo.growth(a_ic);
            let spectra = correlate::Spectra {
                analytic,
                measured: MeasuredSpectrum::from_displacement(&ic_field.field)
                    .scaled(1.0 / (d_ic * d_ic)),
            };
            let ttt_method = spec
                .correlation_method()
                .expect("a method when correlations are on");
            let common = correlate::Common {
                spec: cspec,
                ttt_method,
                ic: roles.ic,
                ic_label: &snaps[roles.ic].label,
                box_size,
                rho_mean,
                spectra: &spectra,
            };
            let mut sets = vec![common.set(&correlate::Selection {
                label: &snaps[roles.select].label,
                figure: "11",
                min_particles: spec.haloes.min_particles,
                max_particles: spec.haloes.max_particles,
                at: roles.select,
                protos: &protos,
                models: &models,
                methods: methods.iter().copied().zip(0..).collect(),
            })];
            for (i, selection) in cspec.selections.iter().enumerate() {
                let extra = ExtraSelection {
                    spec,
                    selection,
                    index: i,
                    roles: &roles,
                    halo_params: &halo_params,
                    cosmo: &cosmo,
                    haloes: &context_h,
                    models: &model_context,
                    ic_field,
                    ttt_method,
                    rho_mean,
                };
                if let Some(set) = extra.run(&common, &mut warnings, progress)? {
                    sets.push(set);
                }
            }
            progress.report("correlations", 1.0);
            Some(Correlations {
                errors: cspec.errors,
                ttt_method: ttt_method.name().into(),
                fit_radius: cspec.fit_radius,
                spectrum: spectra.report(&snaps[roles.ic].label, lag.info().grid),
                sets,
            })
        }
    };

    Ok(AnalysisResult {
        format_version: document::FORMAT_VERSION,
        snapshots: info,
        cosmology: CosmologyInfo {
            omega_m: cosmo.omega_m,
            omega_lambda: cosmo.omega_lambda,
            h: cosmo.h,
            source: cosmo_source.into(),
            t0_gyr: cosmo.t0_gyr(),
        },
        lagrangian: lag.info(),
        haloes,
        stopping,
        tables,
        histograms,
        evolution,
        subsamples,
        unbinding: catalogue.summary,
        correlations,
        warnings,
        provenance: Provenance {
            spec: spec.clone(),
            code_version: context.code_version.clone(),
            inputs: context.inputs.clone(),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-particle snapshot whose header says (Ω_m, Ω_Λ, h).
    fn labelled(
        label: &str,
        a: f64,
        (omega_m, omega_lambda, h): (f64, f64, f64),
    ) -> LabelledSnapshot {
        LabelledSnapshot {
            label: label.into(),
            snapshot: Snapshot {
                redshift: 1.0 / a - 1.0,
                scale_factor: a,
                box_mpc_h: 10.0,
                omega_m,
                omega_lambda,
                h,
                particle_type: 1,
                pos: vec![[1.0; 3]],
                vel: vec![[0.0; 3]],
                ids: vec![1],
                mass: crate::snapshot::ParticleMass::Uniform(1e10),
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
