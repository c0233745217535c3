//! The job spec: what one analysis run does. One JSON document, shared by `ttt analyze` and
//! the HTTP API, with the paper's choice as the default of every field, so `{}` is a valid
//! spec. Unknown fields are rejected (a misspelt option must not silently fall back to a
//! default) and every value is range-checked by [`JobSpec::validate`], with errors that name
//! the field by its JSON path. `openapi/job-spec.schema.json` is the same contract as a JSON
//! Schema; a test keeps the two in step.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

pub use super::resources::ResourceSpec;
pub use crate::halo::catalogue::CatalogueObjects;

/// The most further halo selections of the correlations.
pub const MAX_SELECTIONS: usize = 8;

/// A complete job spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JobSpec {
    /// Which uploaded snapshot plays which role.
    pub snapshots: SnapshotRoles,
    /// Halo finding at the selection snapshot (§3).
    pub haloes: HaloSpec,
    /// Where the Lagrangian positions q come from.
    pub lagrangian: LagrangianSpec,
    /// The shear-tensor methods to run (§4), in this order.
    pub shear_methods: Vec<ShearMethod>,
    /// Whether to add the third-order term to the top-hat prediction.
    pub third_order: bool,
    /// The stopping-time rules for the growth of the TTT spin (§5).
    pub stopping: Vec<StoppingSpec>,
    /// How the per-halo times t_ta and t_1D measure the proto-halo's linear δ0 and λ1.
    pub collapse: CollapseSpec,
    /// How the top-hat smoothed derivatives are evaluated.
    pub tophat: TophatSpec,
    /// The cosmology; `null` takes it from the IC snapshot's header.
    pub cosmology: Option<CosmologySpec>,
    /// Thresholds of the subsamples the paper's text quotes.
    pub subsamples: SubsampleSpec,
    /// Spin–spin correlations and the alignment models (§§7–8); `null` skips them.
    pub correlations: Option<CorrelationSpec>,
    /// What the job asks a batch scheduler (Slurm) for; `null`, or an unset field, takes the
    /// server's setting or the estimate from the job's size. No effect on the results, so not
    /// written when `null` and never into a result document ([`JobSpec::recorded`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resources: Option<ResourceSpec>,
    /// How the service spreads the job over processes; `null` runs it as one. No effect on
    /// the results, written as `resources` is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub execution: Option<ExecutionSpec>,
}

/// The most tasks a job's per-halo stage may be split into.
pub const MAX_SPLIT: u32 = 1024;

/// How the service spreads a job over processes (or Slurm tasks).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecutionSpec {
    /// Tasks the per-halo stage runs as, each over a contiguous range of haloes, before one
    /// more combines their records into the document.
    pub split: u32,
}

impl Default for ExecutionSpec {
    fn default() -> Self {
        Self { split: 1 }
    }
}

impl JobSpec {
    /// The spec as a result document records it: without what says only how and where the
    /// job ran (`resources`, `execution`), so that a job split over tasks, or given other
    /// resources, has the same document byte for byte.
    pub fn recorded(&self) -> Self {
        Self {
            resources: None,
            execution: None,
            ..self.clone()
        }
    }

    /// The tasks the per-halo stage is split into (1: not split).
    pub fn split(&self) -> u32 {
        self.execution.map_or(1, |e| e.split)
    }
}

/// The haloes task `task` of `tasks` takes of `n`: contiguous ranges, in order, covering
/// 0..n, their sizes differing by at most one.
pub fn task_range(n: usize, task: u32, tasks: u32) -> std::ops::Range<usize> {
    let tasks = tasks.max(1) as usize;
    let task = (task as usize).min(tasks);
    let bound = |t: usize| (n as u128 * t as u128 / tasks as u128) as usize;
    bound(task)..bound((task + 1).min(tasks))
}

impl Default for JobSpec {
    fn default() -> Self {
        Self {
            snapshots: SnapshotRoles::default(),
            haloes: HaloSpec::default(),
            lagrangian: LagrangianSpec::Lattice {},
            shear_methods: vec![
                ShearMethod::Tophat,
                ShearMethod::FitTotal,
                ShearMethod::FitExternal,
            ],
            third_order: true,
            stopping: vec![
                StoppingSpec {
                    rule: StoppingRule::Turnaround,
                    fraction: Fraction::Calibrate,
                },
                StoppingSpec {
                    rule: StoppingRule::FirstAxis,
                    fraction: Fraction::Calibrate,
                },
                StoppingSpec {
                    rule: StoppingRule::Fixed,
                    fraction: Fraction::Calibrate,
                },
            ],
            collapse: CollapseSpec::default(),
            tophat: TophatSpec::default(),
            cosmology: None,
            subsamples: SubsampleSpec::default(),
            correlations: Some(CorrelationSpec::default()),
            resources: None,
            execution: None,
        }
    }
}

/// Snapshot roles by label. Unset roles are inferred from the snapshots' scale factors: the
/// earliest is the IC snapshot, the latest the selection one, and the rest (except a
/// Lagrangian-positions snapshot) are the intermediate ones.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SnapshotRoles {
    /// The initial conditions (paper: z = 50).
    pub ic: Option<String>,
    /// Where haloes are selected (paper: z = 0).
    pub select: Option<String>,
    /// Intermediate snapshots (paper: z = 3, 1.2, 0.6, 0.2).
    pub others: Option<Vec<String>>,
}

/// Halo finding (§3); the defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HaloSpec {
    /// Where the groups come from: friends-of-friends run here (`fof`), or the simulation
    /// code's own catalogue of the selection snapshot (`catalogue`).
    pub source: HaloSource,
    /// With `source = "catalogue"`, the catalogue's label.
    pub label: Option<String>,
    /// With `source = "catalogue"`, which of its objects are the haloes.
    pub objects: CatalogueObjects,
    /// FoF linking length in units of the mean inter-particle spacing.
    pub linking_length: f64,
    /// Keep haloes with more bound particles than this.
    pub min_particles: usize,
    /// Keep haloes with at most this many bound particles; `null` for no upper limit.
    pub max_particles: Option<usize>,
    /// Iterative unbinding; `false` keeps every FoF member.
    pub unbind: bool,
    /// Include the Hubble flow in the unbinding kinetic energy.
    pub hubble_flow: bool,
    /// FoF groups with fewer members are dropped before unbinding.
    pub min_group: usize,
    /// Comoving Plummer softening in Mpc/h for the unbinding potential and the fit-external
    /// self-gravity; `null` takes the snapshot's metadata or a tenth of the mean spacing.
    pub softening: Option<f64>,
}

impl Default for HaloSpec {
    fn default() -> Self {
        Self {
            source: HaloSource::Fof,
            label: None,
            objects: CatalogueObjects::Groups,
            linking_length: 0.2,
            min_particles: 100,
            max_particles: Some(3000),
            unbind: true,
            hubble_flow: true,
            min_group: 20,
            softening: None,
        }
    }
}

/// Where the haloes' groups come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HaloSource {
    /// Friends-of-friends on the selection snapshot, with `linking_length` and `min_group`.
    #[default]
    Fof,
    /// The groups (or subhaloes) of an uploaded GADGET-4 `fof_subhalo_tab` catalogue of the
    /// selection snapshot, which must be the group-ordered snapshot the catalogue indexes.
    Catalogue,
}

/// The source of the Lagrangian positions q.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LagrangianSpec {
    /// From the particle IDs (N-GenIC lattice), verified against the IC positions. (A struct
    /// variant, so that a stray field such as `label` is refused rather than ignored.)
    Lattice {},
    /// From a pre-initial (grid or glass) snapshot with the same IDs.
    Snapshot {
        /// Its label.
        label: String,
    },
}

impl Default for LagrangianSpec {
    fn default() -> Self {
        Self::Lattice {}
    }
}

/// A shear-tensor method (§4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShearMethod {
    /// 1: the top-hat smoothed deformation tensor of the linear displacement field.
    Tophat,
    /// 2: the symmetric least-squares fit to the IC velocities (eq. 13).
    FitTotal,
    /// 3: the same after removing the proto-halo's own self-gravity.
    FitExternal,
}

impl ShearMethod {
    /// The name used in result documents.
    pub fn name(self) -> &'static str {
        match self {
            Self::Tophat => "tophat",
            Self::FitTotal => "fit_total",
            Self::FitExternal => "fit_external",
        }
    }
}

/// One stopping-time rule and its fraction f: t_TTT = f·t_x.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoppingSpec {
    /// Which time t_x.
    pub rule: StoppingRule,
    /// f, or calibration so that the median of L_model/L_true at selection is 1.
    #[serde(default)]
    pub fraction: Fraction,
}

/// The time t_x a stopping rule scales.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StoppingRule {
    /// Spherical-collapse turn-around of the smoothed linear overdensity δ0, t_ta (smoothed as
    /// [`CollapseSpec`] says).
    Turnaround,
    /// Zel'dovich collapse along the first principal axis of the smoothed deformation, t_1D.
    FirstAxis,
    /// One epoch for all haloes: the present time t0 (a = 1).
    Fixed,
}

impl StoppingRule {
    /// The name used in table rows: `t_ta`, `t_1D`, `t0`.
    pub fn row_name(self) -> &'static str {
        match self {
            Self::Turnaround => "t_ta",
            Self::FirstAxis => "t_1D",
            Self::Fixed => "t0",
        }
    }
}

/// A given stopping fraction, or the string `"calibrate"`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub enum Fraction {
    /// Find f such that the median of L_model/L_true at the selection snapshot is 1.
    #[default]
    Calibrate,
    /// A fixed f > 0.
    Value(f64),
}

impl Serialize for Fraction {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Calibrate => s.serialize_str("calibrate"),
            Self::Value(v) => s.serialize_f64(*v),
        }
    }
}

impl<'de> Deserialize<'de> for Fraction {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = Fraction;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a positive number or \"calibrate\"")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Fraction, E> {
                if v == "calibrate" {
                    Ok(Fraction::Calibrate)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Fraction, E> {
                Ok(Fraction::Value(v))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Fraction, E> {
                Ok(Fraction::Value(v as f64))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Fraction, E> {
                Ok(Fraction::Value(v as f64))
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// The smoothed linear field the per-halo stopping times are predicted from: δ0 (spherical
/// turn-around, t_ta) and λ1 (first-axis Zel'dovich collapse, t_1D) of the IC displacement
/// field smoothed at the proto-halo's centre of mass q̄ on the scale of its mass.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollapseSpec {
    /// The window: `tophat` of radius R, (4π/3) ρ̄ R³ = M (the paper's smoothing of method 1),
    /// or `gaussian` of the same mass, (2π)^{3/2} ρ̄ R_G³ = M (R_G ≈ 0.643 R).
    pub window: CollapseWindow,
    /// The mass M: the halo's `bound` mass (the proto-halo's) or its `fof` group's.
    pub mass: CollapseMass,
}

/// The smoothing window of [`CollapseSpec`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollapseWindow {
    /// The top-hat of the halo's mass: the same smoothing as the top-hat shear.
    #[default]
    Tophat,
    /// A Gaussian of the same mass.
    Gaussian,
}

/// The mass that sets the smoothing scale of [`CollapseSpec`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollapseMass {
    /// The bound mass, whose particles are the proto-halo.
    #[default]
    Bound,
    /// The mass of the halo's FoF group, before unbinding.
    Fof,
}

/// Evaluation of the top-hat smoothed derivatives at the proto-halo centres.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TophatEvaluationSpec {
    /// The grid for the many small haloes and exact sums for the few large ones (or all exact),
    /// split where a cost model says the job is fastest.
    #[default]
    Auto,
    /// An exact Fourier sum per halo: O(N³) each.
    Exact,
    /// The grid evaluation: the window interpolated at Chebyshev radii, each term evaluated at
    /// the haloes by a non-uniform FFT (see [`crate::torque::tophat::grid`]).
    Grid,
}

/// Top-hat options.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TophatSpec {
    /// How the smoothed derivatives are evaluated.
    pub evaluation: TophatEvaluationSpec,
    /// Deprecated, without effect: the ratio of neighbouring smoothing radii of an earlier grid
    /// evaluation, whose accuracy it set. Still accepted (in (1, 2]) so that specs written for
    /// it run; never written back.
    #[serde(skip_serializing)]
    pub radius_ratio: Option<f64>,
}

/// A Friedmann model with matter and Λ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CosmologySpec {
    /// Ω_m today, in [`crate::cosmology::OMEGA_M_RANGE`].
    pub omega_m: f64,
    /// Ω_Λ today, in [`crate::cosmology::OMEGA_LAMBDA_RANGE`].
    pub omega_lambda: f64,
    /// H0 / (100 km/s/Mpc), in [`crate::cosmology::H_RANGE`].
    pub h: f64,
    /// Whether the snapshot headers' cosmology must agree with this one. Left out when
    /// `check`, so documents and stored metadata without it read and write as before.
    #[serde(default, skip_serializing_if = "HeaderCosmology::is_check")]
    pub headers: HeaderCosmology,
}

/// What a stated cosmology does with the one the snapshot headers carry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeaderCosmology {
    /// Every header that carries a cosmology (Omega0 > 0) must agree with the stated one to
    /// [`HEADER_COSMOLOGY_RTOL`]; a disagreement fails the job naming both.
    #[default]
    Check,
    /// The headers are known to be wrong: the stated cosmology is used without comparing.
    Ignore,
}

impl HeaderCosmology {
    fn is_check(&self) -> bool {
        *self == Self::Check
    }
}

/// The relative difference |stated − header| / max(|stated|, |header|) above which a stated
/// cosmological parameter and a snapshot header's disagree. Headers hold the run's values in
/// double precision; a user types them to a few digits, so values that round to each other at
/// four significant digits (0.3089 and 0.309, 0.6774 and 0.677) must pass, while a different
/// model (0.3 for 0.3089, 3 %) must not.
pub const HEADER_COSMOLOGY_RTOL: f64 = 1e-3;

/// The largest comoving softening a job or a simulation may state, Mpc/h: softening is a
/// fraction of the mean inter-particle spacing, which is below this in any run whose haloes
/// the analysis can resolve.
pub const MAX_SOFTENING_MPC_H: f64 = 10.0;

/// Checks a softening length (`haloes.softening`, a simulation's `softening`): positive,
/// finite and at most [`MAX_SOFTENING_MPC_H`].
///
/// # Errors
/// The field and what is wrong.
pub fn check_softening(field: &str, eps: f64) -> Result<(), SpecError> {
    if eps.is_finite() && eps > 0.0 && eps <= MAX_SOFTENING_MPC_H {
        return Ok(());
    }
    Err(invalid(
        field,
        format!("{eps} is not in (0, {MAX_SOFTENING_MPC_H}] (a comoving length, Mpc/h)"),
    ))
}

impl CosmologySpec {
    /// Checks the ranges ([`crate::cosmology::Cosmology::out_of_range`]) and that the model
    /// expands from a = 0; `at` is the object's JSON path (`cosmology`).
    ///
    /// # Errors
    /// The first invalid field.
    pub fn validate(&self, at: &str) -> Result<(), SpecError> {
        use crate::cosmology::Cosmology;
        if let Some((name, detail)) =
            Cosmology::out_of_range(self.omega_m, self.omega_lambda, self.h)
        {
            return Err(invalid(format!("{at}.{name}"), detail));
        }
        if let Err(e) = Cosmology::new(self.omega_m, self.omega_lambda, self.h) {
            return Err(invalid(at, e.to_string()));
        }
        Ok(())
    }
}

impl SpectrumSpec {
    /// Checks the ranges ([`crate::spectrum::PowerSpectrum::out_of_range`]), which bound the
    /// cost of the normalization, without doing it; `at` is the object's JSON path.
    ///
    /// # Errors
    /// The first invalid field.
    pub fn validate(&self, at: &str) -> Result<(), SpecError> {
        match crate::spectrum::PowerSpectrum::out_of_range(self.gamma, self.n, self.sigma8) {
            Some((name, detail)) => Err(invalid(format!("{at}.{name}"), detail)),
            None => Ok(()),
        }
    }
}

/// Thresholds of the subsamples quoted in the paper's text.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SubsampleSpec {
    /// The well-resolved subsample: N_bound ≥ this (paper: 1000).
    pub large_min_particles: usize,
    /// "Good" direction predictions are within this angle, degrees (paper: 30).
    pub good_angle_deg: f64,
    /// "Severe" mispredictions are off by more than this factor (paper: 3).
    pub severe_factor: f64,
    /// "Reasonably good" predictions are within this relative error (paper: 0.3).
    pub good_amplitude: f64,
    /// Spin growth between the last snapshots counts as "weak" within this fraction (paper: 0.2).
    pub weak_evolution: f64,
    /// Top-hat directions off by more than this are "misaligned", degrees (paper: 60).
    pub misaligned_angle_deg: f64,
}

impl Default for SubsampleSpec {
    fn default() -> Self {
        Self {
            large_min_particles: 1000,
            good_angle_deg: 30.0,
            severe_factor: 3.0,
            good_amplitude: 0.3,
            weak_evolution: 0.2,
            misaligned_angle_deg: 60.0,
        }
    }
}

/// Spin–spin correlations η(r), η₂(r) (§7) and the alignment models (§8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CorrelationSpec {
    /// Logarithmic bins of comoving separation.
    pub bins: BinSpec,
    /// How the one-sigma errors are estimated.
    pub errors: crate::correlation::ErrorEstimate,
    /// The shear method whose TTT spins are correlated (one of `shear_methods`); `null` takes
    /// the first of them.
    pub ttt_method: Option<ShearMethod>,
    /// The amplitude a of the models is fitted in the bin holding this separation, Mpc/h
    /// (paper: r ≈ 3).
    pub fit_radius: f64,
    /// Mass of the top-hat smoothing of ξ_M and σ_M, M☉/h; `null` takes the smallest halo of
    /// each selection (the paper's choice).
    pub smoothing_mass: Option<f64>,
    /// The analytic linear spectrum; `null` takes the simulation's metadata when it has one.
    /// The spectrum measured from the IC displacements is always used as well.
    pub spectrum: Option<SpectrumSpec>,
    /// Further selections: haloes found at another snapshot with their own size cut (the
    /// paper's Fig. 12: z = 1 with at least 100 and at least 10 particles).
    pub selections: Vec<SelectionSpec>,
}

impl Default for CorrelationSpec {
    fn default() -> Self {
        Self {
            bins: BinSpec::default(),
            errors: crate::correlation::ErrorEstimate::default(),
            ttt_method: None,
            fit_radius: 3.0,
            smoothing_mass: None,
            spectrum: None,
            selections: Vec::new(),
        }
    }
}

/// Logarithmic separation bins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BinSpec {
    /// Lower edge of the first bin, comoving Mpc/h.
    pub r_min: f64,
    /// Upper edge of the last bin, comoving Mpc/h.
    pub r_max: f64,
    /// Number of bins.
    pub count: usize,
}

impl Default for BinSpec {
    fn default() -> Self {
        Self {
            r_min: 0.3,
            r_max: 20.0,
            count: 12,
        }
    }
}

/// A linear CDM spectrum at z = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpectrumSpec {
    /// Transfer-function fit: `ebw` or `bbks`.
    pub transfer: crate::spectrum::Transfer,
    /// Shape parameter Γ, in [`crate::spectrum::GAMMA_RANGE`].
    pub gamma: f64,
    /// Primordial index, in [`crate::spectrum::N_RANGE`].
    #[serde(default = "one")]
    pub n: f64,
    /// σ(8 Mpc/h) at z = 0, in [`crate::spectrum::SIGMA8_RANGE`].
    pub sigma8: f64,
}

fn one() -> f64 {
    1.0
}

/// Haloes selected at one snapshot with their own size cut.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectionSpec {
    /// The snapshot's label.
    pub snapshot: String,
    /// Keep haloes with more bound particles than this.
    pub min_particles: usize,
    /// Keep haloes with at most this many; `null` (the default) for no upper limit.
    #[serde(default)]
    pub max_particles: Option<usize>,
}

/// An invalid spec: the JSON path of the field and what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("job spec: {field}: {detail}")]
pub struct SpecError {
    /// JSON path, e.g. `haloes.linking_length` or `stopping[1].fraction`.
    pub field: String,
    /// What is wrong.
    pub detail: String,
}

fn invalid(field: impl Into<String>, detail: impl Into<String>) -> SpecError {
    SpecError {
        field: field.into(),
        detail: detail.into(),
    }
}

/// Serde would also read a struct from a JSON array, field by field in order, so
/// `{"haloes": [0.25]}` would silently set the linking length; every object of the spec must
/// be a JSON object.
fn objects_are_objects(v: &serde_json::Value) -> Result<(), SpecError> {
    use serde_json::Value;
    let must_be_object = |v: &Value, path: &str, nullable: bool| match v {
        Value::Object(_) => Ok(()),
        Value::Null if nullable => Ok(()),
        other => Err(invalid(
            path,
            format!("expected an object, not {}", kind_of(other)),
        )),
    };
    must_be_object(v, "(spec)", false)?;
    for (key, nullable) in [
        ("snapshots", false),
        ("haloes", false),
        ("lagrangian", false),
        ("collapse", false),
        ("tophat", false),
        ("subsamples", false),
        ("cosmology", true),
        ("correlations", true),
    ] {
        if let Some(field) = v.get(key) {
            must_be_object(field, key, nullable)?;
        }
    }
    if let Some(c) = v.get("correlations") {
        for (key, nullable) in [("bins", false), ("errors", false), ("spectrum", true)] {
            if let Some(field) = c.get(key) {
                must_be_object(field, &format!("correlations.{key}"), nullable)?;
            }
        }
        if let Some(Value::Array(sel)) = c.get("selections") {
            for (i, s) in sel.iter().enumerate() {
                must_be_object(s, &format!("correlations.selections[{i}]"), false)?;
            }
        }
    }
    if let Some(Value::Array(rules)) = v.get("stopping") {
        for (i, r) in rules.iter().enumerate() {
            must_be_object(r, &format!("stopping[{i}]"), false)?;
        }
    }
    Ok(())
}

/// What kind of JSON value `v` is, for messages ("expected an object, not an array").
pub fn kind_of(v: &serde_json::Value) -> &'static str {
    match v {
        serde_json::Value::Null => "null",
        serde_json::Value::Bool(_) => "a boolean",
        serde_json::Value::Number(_) => "a number",
        serde_json::Value::String(_) => "a string",
        serde_json::Value::Array(_) => "an array",
        serde_json::Value::Object(_) => "an object",
    }
}

impl JobSpec {
    /// The shear method whose TTT spins the correlations use.
    pub fn correlation_method(&self) -> Option<ShearMethod> {
        let c = self.correlations.as_ref()?;
        c.ttt_method.or_else(|| self.shear_methods.first().copied())
    }

    /// Parses and validates a spec from JSON text.
    ///
    /// # Errors
    /// Malformed JSON, unknown fields, wrong types or impossible values, naming the field.
    pub fn from_json(text: &str) -> Result<Self, SpecError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| invalid("(spec)", e.to_string()))?;
        objects_are_objects(&value)?;
        let de = &mut serde_json::Deserializer::from_str(text);
        let spec: Self = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." { "(spec)".into() } else { path };
            invalid(field, e.into_inner().to_string())
        })?;
        spec.validate()?;
        spec.check_moot_fields(&value)?;
        Ok(spec)
    }

    /// Refuses options the spec states but that would have no effect, so that a user who sets
    /// them learns they do not apply: FoF's linking length when the groups come from a
    /// catalogue and no further selection runs FoF.
    fn check_moot_fields(&self, value: &serde_json::Value) -> Result<(), SpecError> {
        let further_fof = self
            .correlations
            .as_ref()
            .is_some_and(|c| !c.selections.is_empty());
        if self.haloes.source == HaloSource::Catalogue
            && !further_fof
            && value
                .get("haloes")
                .is_some_and(|h| h.get("linking_length").is_some())
        {
            return Err(invalid(
                "haloes.linking_length",
                "the groups come from the catalogue; the linking length only applies to \
                 friends-of-friends (source \"fof\", or further correlation selections)",
            ));
        }
        Ok(())
    }

    /// Every snapshot label the spec names, with the field naming it (`snapshots.ic`,
    /// `snapshots.others[2]`, `lagrangian.label`, `correlations.selections[0].snapshot`, …),
    /// in spec order: what a service must find among a simulation's snapshots.
    pub fn named_labels(&self) -> Vec<(String, &str)> {
        let mut named = Vec::new();
        let roles = &self.snapshots;
        if let Some(l) = &roles.ic {
            named.push(("snapshots.ic".to_string(), l.as_str()));
        }
        if let Some(l) = &roles.select {
            named.push(("snapshots.select".to_string(), l.as_str()));
        }
        for (i, l) in roles.others.iter().flatten().enumerate() {
            named.push((format!("snapshots.others[{i}]"), l.as_str()));
        }
        if let LagrangianSpec::Snapshot { label } = &self.lagrangian {
            named.push(("lagrangian.label".to_string(), label.as_str()));
        }
        if let Some(c) = &self.correlations {
            for (i, s) in c.selections.iter().enumerate() {
                named.push((
                    format!("correlations.selections[{i}].snapshot"),
                    s.snapshot.as_str(),
                ));
            }
        }
        named
    }

    /// Checks every value's range and the consistency of the lists.
    ///
    /// # Errors
    /// The first invalid field.
    pub fn validate(&self) -> Result<(), SpecError> {
        if let Some(e) = &self.execution
            && !(1..=MAX_SPLIT).contains(&e.split)
        {
            return Err(invalid(
                "execution.split",
                format!("{} is not in 1 … {MAX_SPLIT}", e.split),
            ));
        }
        if let Some(r) = &self.resources {
            r.validate()
                .map_err(|(field, e)| invalid(format!("resources.{field}"), e))?;
        }
        let h = &self.haloes;
        match (h.source, &h.label) {
            (HaloSource::Catalogue, None) => {
                return Err(invalid(
                    "haloes.label",
                    "source \"catalogue\" needs the label of an uploaded catalogue",
                ));
            }
            (HaloSource::Catalogue, Some(l)) if l.is_empty() => {
                return Err(invalid("haloes.label", "is empty"));
            }
            (HaloSource::Fof, Some(_)) => {
                return Err(invalid(
                    "haloes.label",
                    "names a catalogue, which only source \"catalogue\" uses",
                ));
            }
            _ => {}
        }
        if h.source == HaloSource::Fof && h.objects != CatalogueObjects::Groups {
            return Err(invalid(
                "haloes.objects",
                "chooses a catalogue's objects, which only source \"catalogue\" uses",
            ));
        }
        if !(h.linking_length > 0.0 && h.linking_length < 1.0) {
            return Err(invalid(
                "haloes.linking_length",
                format!(
                    "{} is not in (0, 1) (units of the mean inter-particle spacing)",
                    h.linking_length
                ),
            ));
        }
        if let Some(max) = h.max_particles
            && max <= h.min_particles
        {
            return Err(invalid(
                "haloes.max_particles",
                format!(
                    "{max} must exceed min_particles = {} (haloes have min < N ≤ max)",
                    h.min_particles
                ),
            ));
        }
        if h.min_group < 2 {
            return Err(invalid(
                "haloes.min_group",
                format!("{} must be at least 2", h.min_group),
            ));
        }
        if h.min_particles < 3 {
            return Err(invalid(
                "haloes.min_particles",
                format!(
                    "{} is too small: a deformation-tensor fit needs at least 4 particles",
                    h.min_particles
                ),
            ));
        }
        if let Some(eps) = h.softening {
            check_softening("haloes.softening", eps)?;
        }
        if let LagrangianSpec::Snapshot { label } = &self.lagrangian
            && label.is_empty()
        {
            return Err(invalid("lagrangian.label", "is empty"));
        }
        let roles = &self.snapshots;
        for (field, label) in [
            ("snapshots.ic", &roles.ic),
            ("snapshots.select", &roles.select),
        ] {
            if label.as_ref().is_some_and(String::is_empty) {
                return Err(invalid(field, "is empty"));
            }
        }
        for (i, label) in roles.others.iter().flatten().enumerate() {
            if label.is_empty() {
                return Err(invalid(format!("snapshots.others[{i}]"), "is empty"));
            }
        }
        if let Some(ratio) = self.tophat.radius_ratio
            && !(ratio > 1.0 && ratio <= 2.0)
        {
            return Err(invalid(
                "tophat.radius_ratio",
                format!("{ratio} is not in (1, 2]"),
            ));
        }
        if self.shear_methods.is_empty() {
            return Err(invalid("shear_methods", "needs at least one method"));
        }
        for (i, m) in self.shear_methods.iter().enumerate() {
            if self.shear_methods[..i].contains(m) {
                return Err(invalid(
                    format!("shear_methods[{i}]"),
                    format!("{} is listed twice", m.name()),
                ));
            }
        }
        for (i, s) in self.stopping.iter().enumerate() {
            if self.stopping[..i].iter().any(|o| o.rule == s.rule) {
                return Err(invalid(
                    format!("stopping[{i}].rule"),
                    format!("{} is listed twice", s.rule.row_name()),
                ));
            }
            if let Fraction::Value(f) = s.fraction
                && !(f.is_finite() && f > 0.0)
            {
                return Err(invalid(
                    format!("stopping[{i}].fraction"),
                    format!("{f} is not a positive number"),
                ));
            }
        }
        if let Some(c) = &self.cosmology {
            c.validate("cosmology")?;
        }
        let s = &self.subsamples;
        if !(s.good_angle_deg > 0.0 && s.good_angle_deg < 180.0) {
            return Err(invalid(
                "subsamples.good_angle_deg",
                format!("{} is not in (0, 180)", s.good_angle_deg),
            ));
        }
        if !(s.misaligned_angle_deg > 0.0 && s.misaligned_angle_deg < 180.0) {
            return Err(invalid(
                "subsamples.misaligned_angle_deg",
                format!("{} is not in (0, 180)", s.misaligned_angle_deg),
            ));
        }
        if !(s.severe_factor.is_finite() && s.severe_factor > 1.0) {
            return Err(invalid(
                "subsamples.severe_factor",
                format!("{} must exceed 1", s.severe_factor),
            ));
        }
        for (name, v) in [
            ("subsamples.good_amplitude", s.good_amplitude),
            ("subsamples.weak_evolution", s.weak_evolution),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return Err(invalid(name, format!("{v} is not in (0, 1)")));
            }
        }
        if let Some(c) = &self.correlations {
            self.validate_correlations(c)?;
        }
        Ok(())
    }

    fn validate_correlations(&self, c: &CorrelationSpec) -> Result<(), SpecError> {
        use crate::correlation::ErrorEstimate;
        let b = &c.bins;
        if !(b.r_min.is_finite() && b.r_min > 0.0) {
            return Err(invalid(
                "correlations.bins.r_min",
                format!("{} is not a positive length (Mpc/h)", b.r_min),
            ));
        }
        if !(b.r_max.is_finite() && b.r_max > b.r_min) {
            return Err(invalid(
                "correlations.bins.r_max",
                format!("{} must exceed r_min = {}", b.r_max, b.r_min),
            ));
        }
        if !(1..=200).contains(&b.count) {
            return Err(invalid(
                "correlations.bins.count",
                format!("{} is not in [1, 200]", b.count),
            ));
        }
        match c.errors {
            ErrorEstimate::Jackknife { side } if !(2..=16).contains(&side) => {
                return Err(invalid(
                    "correlations.errors.side",
                    format!("{side} is not in [2, 16] (sub-volumes per side)"),
                ));
            }
            ErrorEstimate::Bootstrap { samples, .. } if !(2..=10_000).contains(&samples) => {
                return Err(invalid(
                    "correlations.errors.samples",
                    format!("{samples} is not in [2, 10000]"),
                ));
            }
            _ => {}
        }
        if let Some(m) = c.ttt_method
            && !self.shear_methods.contains(&m)
        {
            return Err(invalid(
                "correlations.ttt_method",
                format!("{} is not one of shear_methods", m.name()),
            ));
        }
        if !(c.fit_radius >= b.r_min && c.fit_radius < b.r_max) {
            return Err(invalid(
                "correlations.fit_radius",
                format!(
                    "{} is outside the bins [{}, {}) Mpc/h",
                    c.fit_radius, b.r_min, b.r_max
                ),
            ));
        }
        if let Some(m) = c.smoothing_mass
            && !(m.is_finite() && m > 0.0)
        {
            return Err(invalid(
                "correlations.smoothing_mass",
                format!("{m} is not a positive mass (M☉/h)"),
            ));
        }
        if let Some(p) = &c.spectrum {
            p.validate("correlations.spectrum")?;
        }
        if c.selections.len() > MAX_SELECTIONS {
            return Err(invalid(
                "correlations.selections",
                format!(
                    "{} selections; at most {MAX_SELECTIONS} (each finds and follows its own \
                     haloes)",
                    c.selections.len()
                ),
            ));
        }
        for (i, s) in c.selections.iter().enumerate() {
            let at = |f: &str| format!("correlations.selections[{i}].{f}");
            if s.snapshot.is_empty() {
                return Err(invalid(at("snapshot"), "is empty"));
            }
            if s.min_particles < 3 {
                return Err(invalid(
                    at("min_particles"),
                    format!(
                        "{} is too small: a spin needs at least 4 particles",
                        s.min_particles
                    ),
                ));
            }
            if let Some(max) = s.max_particles
                && max <= s.min_particles
            {
                return Err(invalid(
                    at("max_particles"),
                    format!("{max} must exceed min_particles = {}", s.min_particles),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn work_that_multiplies_is_bounded_at_submission() {
        // The deprecated radius ratio is still range-checked, and never written back.
        let err = JobSpec::from_json(r#"{"tophat": {"evaluation": "grid", "radius_ratio": 1.0}}"#)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("tophat.radius_ratio") && err.contains("not in (1, 2]"),
            "{err}"
        );
        let old = JobSpec::from_json(r#"{"tophat": {"evaluation": "grid", "radius_ratio": 1.05}}"#)
            .unwrap();
        assert_eq!(old.tophat.radius_ratio, Some(1.05));
        let written = serde_json::to_string(&old).unwrap();
        assert!(!written.contains("radius_ratio"), "{written}");
        let selection = SelectionSpec {
            snapshot: "z1".into(),
            min_particles: 3,
            max_particles: None,
        };
        // Selections are counted.
        let mut spec = JobSpec::default();
        let c = spec.correlations.as_mut().unwrap();
        c.selections = vec![selection; MAX_SELECTIONS + 1];
        let err = spec.validate().unwrap_err().to_string();
        assert!(
            err.contains("correlations.selections") && err.contains("at most 8"),
            "{err}"
        );
    }

    #[test]
    fn absurd_physics_is_refused_naming_the_field() {
        let spectrum = |gamma: &str, n: &str, sigma8: &str| {
            format!(
                r#"{{"correlations": {{"spectrum": {{"transfer": "ebw", "gamma": {gamma}, "n": {n}, "sigma8": {sigma8}}}}}}}"#
            )
        };
        let cosmology = |om: &str, ol: &str, h: &str| {
            format!(r#"{{"cosmology": {{"omega_m": {om}, "omega_lambda": {ol}, "h": {h}}}}}"#)
        };
        let cases = [
            (cosmology("0.3", "0.7", "1.7e16"), "cosmology.h"),
            (cosmology("0.3", "-1e16", "0.7"), "cosmology.omega_lambda"),
            (cosmology("1e-300", "0", "0.7"), "cosmology.omega_m"),
            (cosmology("2.5", "0", "0.7"), "cosmology.omega_m"),
            (
                spectrum("0.21", "1", "5e-324"),
                "correlations.spectrum.sigma8",
            ),
            (spectrum("0.21", "4.1", "0.8"), "correlations.spectrum.n"),
            (
                spectrum("1e-300", "1", "0.8"),
                "correlations.spectrum.gamma",
            ),
            (
                r#"{"haloes": {"softening": 1e3}}"#.to_string(),
                "haloes.softening",
            ),
        ];
        for (text, field) in cases {
            let err = JobSpec::from_json(&text).unwrap_err();
            assert_eq!(err.field, field, "{text}: {err}");
            assert!(err.detail.contains("is not in"), "{text}: {err}");
        }
        // Inside the ranges, a model that bounces is still refused as a whole.
        let err = JobSpec::from_json(&cosmology("0.1", "2", "0.7")).unwrap_err();
        assert!(
            err.field == "cosmology" && err.detail.contains("bounces"),
            "{err}"
        );
    }

    #[test]
    fn a_checked_cosmology_is_written_as_before() {
        let text = r#"{"cosmology": {"omega_m": 1, "omega_lambda": 0, "h": 0.5}}"#;
        let spec = JobSpec::from_json(text).unwrap();
        let c = spec.cosmology.unwrap();
        assert_eq!(c.headers, HeaderCosmology::Check);
        assert_eq!(
            serde_json::to_string(&c).unwrap(),
            r#"{"omega_m":1.0,"omega_lambda":0.0,"h":0.5}"#
        );
        let ignore = CosmologySpec {
            headers: HeaderCosmology::Ignore,
            ..c
        };
        let written = serde_json::to_string(&ignore).unwrap();
        assert!(written.ends_with(r#""headers":"ignore"}"#), "{written}");
        assert_eq!(
            serde_json::from_str::<CosmologySpec>(&written).unwrap(),
            ignore
        );
    }

    #[test]
    fn the_empty_spec_is_the_paper() {
        let spec = JobSpec::from_json("{}").unwrap();
        assert_eq!(spec, JobSpec::default());
        assert_eq!(spec.haloes.max_particles, Some(3000));
        assert_eq!(spec.stopping.len(), 3);
        // Serialising and parsing again gives the same spec.
        let text = serde_json::to_string(&spec).unwrap();
        assert_eq!(JobSpec::from_json(&text).unwrap(), spec);
    }

    #[test]
    fn errors_name_the_field() {
        let cases = [
            (
                r#"{"haloes": {"linking_lenght": 0.2}}"#,
                "haloes.linking_lenght",
            ),
            (
                r#"{"haloes": {"linking_length": -1}}"#,
                "haloes.linking_length",
            ),
            (
                r#"{"stopping": [{"rule": "turnaround", "fraction": "x"}]}"#,
                "stopping[0].fraction",
            ),
            (
                r#"{"stopping": [{"rule": "fixed", "fraction": 0}]}"#,
                "stopping[0].fraction",
            ),
            (r#"{"lagrangian": {"kind": "glass"}}"#, "lagrangian"),
            (
                r#"{"shear_methods": ["tophat", "tophat"]}"#,
                "shear_methods[1]",
            ),
            (r#"{"bogus": 1}"#, "bogus"),
            (r#"{"haloes": [0.25]}"#, "haloes"),
            (r#"[]"#, "(spec)"),
            (
                r#"{"lagrangian": {"kind": "lattice", "label": "ic"}}"#,
                "lagrangian",
            ),
            (r#"{"snapshots": {"ic": ""}}"#, "snapshots.ic"),
            (
                r#"{"haloes": {"min_particles": 100, "max_particles": 50}}"#,
                "haloes.max_particles",
            ),
        ];
        for (text, field) in cases {
            let err = JobSpec::from_json(text).unwrap_err();
            assert!(err.field.starts_with(field), "{text}: {err}");
        }
        let err = JobSpec::from_json(r#"{"haloes": {"linking_lenght": 0.2}}"#).unwrap_err();
        assert!(err.detail.contains("linking_lenght"), "{err}");
    }

    #[test]
    fn the_issue_example_parses() {
        let text = r#"{
          "snapshots": {"ic": "z50", "select": "z0", "others": ["z3", "z1.2", "z0.6", "z0.2"]},
          "haloes": {"linking_length": 0.2, "min_particles": 100, "max_particles": 3000, "unbind": true},
          "lagrangian": {"kind": "lattice"},
          "shear_methods": ["tophat", "fit_total", "fit_external"],
          "third_order": true,
          "stopping": [
            {"rule": "turnaround", "fraction": "calibrate"},
            {"rule": "first_axis", "fraction": "calibrate"},
            {"rule": "fixed", "fraction": 0.35}
          ]
        }"#;
        let spec = JobSpec::from_json(text).unwrap();
        assert_eq!(spec.stopping[2].fraction, Fraction::Value(0.35));
        assert_eq!(spec.snapshots.others.as_ref().unwrap().len(), 4);
    }
}
