//! The result document of one analysis: what the CLI writes and the service stores and serves.
//! Every map is a `BTreeMap` and every list has a fixed order, so the same inputs serialise to
//! the same bytes.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::alignment::{DirectAmplitude, FittedAmplitude, ModelPoint};
use crate::correlation::{CorrelationBin, ErrorEstimate};
use crate::halo::UnbindingSummary;
use crate::snapshot::LatticeConvention;
use crate::spectrum::PowerSpectrum;
use crate::stats::Summary;

use super::spec::JobSpec;

/// Version of the document layout; bumped on any incompatible change.
pub const FORMAT_VERSION: u32 = 2;

/// Everything one job measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnalysisResult {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The snapshots used, in time order.
    pub snapshots: Vec<SnapshotInfo>,
    /// The cosmology used for growth factors, times and the self-gravity velocity.
    pub cosmology: CosmologyInfo,
    /// How the Lagrangian positions were obtained.
    pub lagrangian: LagrangianInfo,
    /// One record per selected halo, largest FoF group first.
    pub haloes: Vec<HaloRecord>,
    /// The stopping fractions used, given or calibrated, per method and rule.
    pub stopping: Vec<StoppingResult>,
    /// The rows of the paper's Tables 1 and 2.
    pub tables: Tables,
    /// The distributions behind the paper's histograms, one per table row.
    pub histograms: Vec<Histogram>,
    /// The evolution of the true spin (Figs 5 and 9).
    pub evolution: Evolution,
    /// The subsamples quoted in the paper's text.
    pub subsamples: Subsamples,
    /// The §3 unbinding statistics.
    pub unbinding: UnbindingSummary,
    /// Spin–spin correlations and the alignment models (§§7–8); `null` when the spec skips
    /// them.
    pub correlations: Option<Correlations>,
    /// Anything a user should know about this run (a fraction that could not be calibrated,
    /// haloes left out of a method …).
    pub warnings: Vec<String>,
    /// What produced this document.
    pub provenance: Provenance,
}

/// One snapshot's role and time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SnapshotInfo {
    /// The user's label.
    pub label: String,
    /// `ic`, `select`, `other` or `lagrangian`.
    pub role: String,
    /// The redshift rows quote: parsed from a label of the form `z<number>` (the paper's
    /// nominal redshifts), else the header's rounded to two decimals.
    pub z: f64,
    /// The header's redshift (the truth for every growth factor and time).
    pub z_header: f64,
    /// The header's scale factor.
    pub scale_factor: f64,
    /// Cosmic time over the present age t0 (a = 1).
    pub t_over_t0: f64,
    /// Particles.
    pub n_particles: usize,
}

/// The cosmology used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CosmologyInfo {
    /// Ω_m today.
    pub omega_m: f64,
    /// Ω_Λ today.
    pub omega_lambda: f64,
    /// H0 / (100 km/s/Mpc).
    pub h: f64,
    /// Where it came from: `header` or `spec`.
    pub source: String,
    /// The present age, Gyr.
    pub t0_gyr: f64,
}

/// How q was obtained, with the check that justified it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LagrangianInfo {
    /// `lattice` or `snapshot`.
    pub kind: String,
    /// The snapshot whose positions are q (`snapshot` kind).
    pub label: Option<String>,
    /// The ID → site mapping, when the Lagrangian positions form a lattice.
    pub convention: Option<LatticeConvention>,
    /// RMS |x_ic − q| in units of the mean spacing.
    pub rms_displacement_over_spacing: f64,
    /// Largest |x_ic − q| in units of the mean spacing.
    pub max_displacement_over_spacing: f64,
    /// Fraction of particles with |x_ic − q| below half a spacing.
    pub fraction_within_half_spacing: f64,
    /// Side of the grid the top-hat displacement field lives on.
    pub grid: usize,
    /// Whether the top-hat field was CIC-averaged from an irregular (glass) q onto the grid.
    pub cic_averaged: bool,
}

/// One halo and its proto-halo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HaloRecord {
    /// Rank of the FoF group at the selection snapshot (0 = largest).
    pub id: usize,
    /// FoF members.
    pub n_fof: usize,
    /// Bound members (the proto-halo's particles).
    pub n_bound: usize,
    /// Bound mass, M☉/h.
    pub mass: f64,
    /// Top-hat radius R with (4π/3) ρ̄ R³ = mass, comoving Mpc/h.
    pub tophat_radius: f64,
    /// Lagrangian centre of mass q̄ (wrapped into the box), Mpc/h.
    pub q_bar: [f64; 3],
    /// Centre of mass at every snapshot, by label, Mpc/h.
    pub x: BTreeMap<String, [f64; 3]>,
    /// True spin L = a Σ m x′ × v′ at every snapshot, by label, M☉/h · Mpc/h · km/s.
    pub l_true: BTreeMap<String, [f64; 3]>,
    /// TTT spin at the IC time, by method (second order).
    pub l_model: BTreeMap<String, [f64; 3]>,
    /// The third-order top-hat term alone, at the IC time.
    pub l_third: Option<[f64; 3]>,
    /// Smoothed linear overdensity (top-hat unless the spec's `collapse` says otherwise),
    /// extrapolated to a = 1.
    pub delta0: Option<f64>,
    /// Largest eigenvalue of the smoothed −∂S/∂q (as δ0), extrapolated to a = 1.
    pub lambda1: Option<f64>,
    /// Turn-around time over t0; `null` if the halo never turns around (δ0 too small).
    pub t_ta_over_t0: Option<f64>,
    /// First-axis collapse time over t0; `null` if λ1 ≤ 0.
    pub t_1d_over_t0: Option<f64>,
    /// |L_model| / |L_true| at the IC time, by method (and `tophat+3rd`).
    pub ratio_ic: BTreeMap<String, f64>,
    /// Angle between L_model and L_true at the IC time, degrees, by method (and `tophat+3rd`).
    pub angle_ic_deg: BTreeMap<String, f64>,
    /// |L_model(t_stop)| / |L_true| at the selection snapshot, by method, then by rule.
    pub ratio_select: BTreeMap<String, BTreeMap<String, f64>>,
}

/// One field of a [`HaloRecord`] as the result document names it: the one vocabulary of the
/// document, the halo routes, their CSV and HDF5 forms and `ttt haloes`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HaloField {
    /// The document's name.
    pub name: &'static str,
    /// Its unit (`""`: a pure number).
    pub unit: &'static str,
    /// What it is, with its frame and what it is keyed by.
    pub description: &'static str,
}

/// Every field of a [`HaloRecord`], in its order. Spins are about the centre of mass of the
/// bound particles, L = a Σ m (x − x̄) × (v − v̄), with x comoving and v peculiar.
pub const HALO_FIELDS: &[HaloField] = &[
    HaloField {
        name: "id",
        unit: "",
        description: "The group's rank among the FoF groups at the selection snapshot (0 = \
                      largest), or its number in the halo finder's catalogue.",
    },
    HaloField {
        name: "n_fof",
        unit: "",
        description: "Members of the group before unbinding.",
    },
    HaloField {
        name: "n_bound",
        unit: "",
        description: "Bound members: the proto-halo's particles.",
    },
    HaloField {
        name: "mass",
        unit: "M☉/h",
        description: "Bound mass.",
    },
    HaloField {
        name: "tophat_radius",
        unit: "comoving Mpc/h",
        description: "Radius R of the top-hat sphere with (4π/3) ρ̄ R³ = mass.",
    },
    HaloField {
        name: "q_bar",
        unit: "comoving Mpc/h",
        description: "Lagrangian centre of mass of the bound particles, wrapped into the box.",
    },
    HaloField {
        name: "x",
        unit: "comoving Mpc/h",
        description: "Centre of mass of the bound particles at each snapshot, by label, \
                      wrapped into the box.",
    },
    HaloField {
        name: "l_true",
        unit: "M☉/h · Mpc/h · km/s",
        description: "True spin at each snapshot, by label: a Σ m (x − x̄) × (v − v̄) about \
                      the centre of mass, x comoving, v peculiar.",
    },
    HaloField {
        name: "l_model",
        unit: "M☉/h · Mpc/h · km/s",
        description: "Second-order TTT spin at the IC time, by shear method.",
    },
    HaloField {
        name: "l_third",
        unit: "M☉/h · Mpc/h · km/s",
        description: "The third-order top-hat term alone, at the IC time; null without \
                      `third_order`.",
    },
    HaloField {
        name: "delta0",
        unit: "",
        description: "Smoothed linear overdensity at the proto-halo (top-hat unless the \
                      spec's `collapse` says otherwise), extrapolated to a = 1.",
    },
    HaloField {
        name: "lambda1",
        unit: "",
        description: "Largest eigenvalue of the smoothed deformation tensor −∂S/∂q, \
                      extrapolated to a = 1.",
    },
    HaloField {
        name: "t_ta_over_t0",
        unit: "",
        description: "Turn-around time over the present age t0; null if the halo never turns \
                      around.",
    },
    HaloField {
        name: "t_1d_over_t0",
        unit: "",
        description: "First-axis collapse time over t0; null if λ1 ≤ 0.",
    },
    HaloField {
        name: "ratio_ic",
        unit: "",
        description: "|L_model| / |L_true| at the IC time, by method (and `tophat+3rd`).",
    },
    HaloField {
        name: "angle_ic_deg",
        unit: "degrees",
        description: "Angle between L_model and L_true at the IC time, by method (and \
                      `tophat+3rd`).",
    },
    HaloField {
        name: "ratio_select",
        unit: "",
        description: "|L_model(t_stop)| / |L_true| at the selection snapshot, by method, then \
                      by stopping rule.",
    },
];

/// The stopping fraction of one method and rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoppingResult {
    /// `t_ta`, `t_1D` or `t0`.
    pub rule: String,
    /// The method whose median it calibrates.
    pub method: String,
    /// f in t_TTT = f · t_x; `null` when no f brings the median to 1 (see the warnings).
    pub fraction: Option<f64>,
    /// Whether f was calibrated (median of L_model/L_true at selection = 1) or given.
    pub calibrated: bool,
    /// For the fixed rule, the redshift of f · t0.
    pub z_stop: Option<f64>,
    /// Haloes whose stopping time f · t_x is after the selection time (grown until then).
    pub n_until_selection: usize,
}

/// Tables 1 and 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tables {
    /// Table 1: ratios of spin amplitudes.
    pub amplitude: Vec<Row>,
    /// Table 2: angles between spins, degrees. Rows identical by construction to another are
    /// given once (see `notes`).
    pub angle: Vec<Row>,
    /// What a reader of the tables needs to know: which rows are left out and why.
    #[serde(default)]
    pub notes: Vec<String>,
}

/// The note of a job with stopping rules: why Table 2 and Fig. 10 have no row per rule.
pub const ANGLE_STOPPING_NOTE: &str = "Angles do not depend on the stopping rule: a stopped TTT \
(or ZA) spin is its IC-time spin times a positive growth factor, so its direction, and its angle to \
the true spin, is that of the row grown until the selection snapshot (stopping \"none\"). Table 2 \
and Fig. 10 give that row once; Table 1 and Fig. 6 give each rule's amplitudes.";

/// One table row: a comparison and the summary of its distribution over haloes, serialised
/// flat as `{comparison, method, z, z_pair, stopping, n, mean, p2_5, p15_9, p50, p84_1, p97_5,
/// scatter}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Which comparison.
    #[serde(flatten)]
    pub key: RowKey,
    /// Its distribution over the haloes with a finite value.
    #[serde(flatten)]
    pub summary: Summary,
}

/// What identifies a row (and its histogram).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowKey {
    /// `TTT/NB`, `ZA/NB`, `NB/NB` or `TTT/TTT`.
    pub comparison: String,
    /// The method (`tophat`, `tophat+3rd`, `fit_total`, `fit_external`, `ZA`, `NB`, or a pair).
    pub method: String,
    /// The redshift of the compared spin (the first of a pair).
    pub z: f64,
    /// For NB/NB: `numerator/denominator` redshifts.
    pub z_pair: Option<String>,
    /// `none` (grown until the snapshot, or no growth involved: the IC time, NB/NB, TTT/TTT),
    /// or the rule that stopped the growth: `t_ta`, `t_1D`, `t0`. Documents of format 1 wrote
    /// `null` where growth does not apply; it reads as `none`.
    #[serde(deserialize_with = "null_as_none")]
    pub stopping: String,
}

/// The stopping of a row without a rule.
pub const NO_STOPPING: &str = "none";

fn null_as_none<'de, D: serde::Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    Ok(Option::<String>::deserialize(d)?.unwrap_or_else(|| NO_STOPPING.into()))
}

/// The histogram of one row's distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Histogram {
    /// `amplitude` or `angle`.
    pub table: String,
    /// The row it belongs to.
    #[serde(flatten)]
    pub key: RowKey,
    /// The paper's figure showing this distribution, if any.
    pub figure: Option<String>,
    /// Bin edges (ratios: log-spaced, 0.1 dex; angles: degrees, 5° wide).
    pub edges: Vec<f64>,
    /// Haloes per bin.
    pub counts: Vec<usize>,
    /// Values below the first edge.
    pub below: usize,
    /// Values above the last edge.
    pub above: usize,
    /// For angles: the expected count per bin for random orientations, n (cos θ_a − cos θ_b)/2.
    pub random: Option<Vec<f64>>,
}

/// Mean and 68.3 % interval of a quantity over haloes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Band {
    /// Haloes with a finite value.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 15.9th percentile.
    pub p15_9: f64,
    /// 84.1st percentile.
    pub p84_1: f64,
}

/// The true spin at one snapshot relative to the selection and IC spins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvolutionPoint {
    /// Snapshot label.
    pub label: String,
    /// Nominal redshift.
    pub z: f64,
    /// t / t_sel (t_sel: the selection snapshot's time; t0 of the paper).
    pub t_over_t_select: f64,
    /// |L(t)| / |L(t_sel)|.
    pub ratio_to_select: Option<Band>,
    /// |L(t)| / |L(t_ic)|.
    pub ratio_to_ic: Option<Band>,
    /// Angle between L(t) and L(t_sel), degrees.
    pub angle_to_select_deg: Option<Band>,
    /// Angle between L(t) and L(t_ic), degrees.
    pub angle_to_ic_deg: Option<Band>,
    /// The linear (ZA) growth a²Ḋ relative to the IC time, for comparison with ratio_to_ic.
    pub linear_growth_from_ic: f64,
}

/// A power-law fit y = A · x^p by least squares in log y against log x.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PowerLawFit {
    /// A.
    pub amplitude: f64,
    /// p.
    pub exponent: f64,
    /// Points used.
    pub n_points: usize,
    /// RMS residual in ln y.
    pub rms_log_residual: f64,
}

/// How spins change between the last three snapshots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LateEvolution {
    /// The three labels, in time order.
    pub labels: [String; 3],
    /// Haloes whose |L| falls at both steps.
    pub fraction_falling: f64,
    /// Their mean fractional loss 1 − L_last/L_first.
    pub mean_loss: Option<f64>,
    /// Haloes whose |L| rises at both steps.
    pub fraction_rising: f64,
    /// Their mean fractional gain L_last/L_first − 1.
    pub mean_gain: Option<f64>,
    /// Haloes with |L_last/L_first − 1| below the spec's weak-evolution threshold.
    pub fraction_weak: f64,
    /// That threshold.
    pub weak_threshold: f64,
}

/// Figs 5 and 9.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evolution {
    /// One point per snapshot, in time order.
    pub points: Vec<EvolutionPoint>,
    /// Mean angle to L(t_sel) fitted as A (1 − t/t_sel)^α (paper: 41°, α = 0.75).
    pub angle_to_select_fit: Option<PowerLawFit>,
    /// Mean angle to L(t_ic) fitted as A (t/t_sel)^β (paper: 41°, β = 0.55).
    pub angle_to_ic_fit: Option<PowerLawFit>,
    /// Falling, rising and weakly evolving spins between the last three snapshots.
    pub late: Option<LateEvolution>,
}

/// A subsample's amplitude and angle rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubsampleRows {
    /// What selects it.
    pub selection: String,
    /// Haloes in it.
    pub n_haloes: usize,
    /// Its fraction of all haloes.
    pub fraction: f64,
    /// Amplitude rows on it.
    pub amplitude: Vec<Row>,
    /// Angle rows on it.
    pub angle: Vec<Row>,
}

/// The subsamples quoted in the paper's text (§§5–6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Subsamples {
    /// N_bound ≥ the spec's threshold: the IC-time rows.
    pub large: SubsampleRows,
    /// Top-hat direction within the spec's angle of the true one at the IC time: good / bad.
    pub direction_good: SubsampleRows,
    /// The complement of `direction_good`.
    pub direction_bad: SubsampleRows,
    /// Fraction within the angle and within the amplitude tolerance at once (paper: 31 %).
    pub fraction_good_direction_and_amplitude: f64,
    /// Deciles of the specific angular momentum |L_true(t_ic)|/M, lowest first: IC-time rows.
    pub specific_angular_momentum_deciles: Vec<SubsampleRows>,
    /// Second-order top-hat over-predicts by more than the severe factor: rows for the
    /// second order and with the third-order term (`null` without both).
    pub severe_over: Option<SubsampleRows>,
    /// Under-predicts by more than the severe factor.
    pub severe_under: Option<SubsampleRows>,
    /// Within the amplitude tolerance.
    pub amplitude_good: Option<SubsampleRows>,
    /// Of the severe cases, the fraction the third-order term brings closer (paper: ~75 %).
    pub severe_improved_by_third_order: Option<f64>,
    /// Top-hat direction off by more than the misaligned angle: fraction the third-order term
    /// improves (paper: 70 % for > 60°).
    pub misaligned_improved_by_third_order: Option<f64>,
    /// The rest: fraction improved (paper: 54 %).
    pub aligned_improved_by_third_order: Option<f64>,
}

/// Where the document came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The spec as run (defaults filled in).
    pub spec: JobSpec,
    /// Version of the code.
    pub code_version: String,
    /// The input files, by label.
    pub inputs: Vec<InputInfo>,
}

/// One input snapshot's identity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputInfo {
    /// Label.
    pub label: String,
    /// SHA-256 of the file's bytes (all parts of a multi-file snapshot, in order), hex.
    pub sha256: Option<String>,
}

/// Spin–spin correlations η(r), η₂(r) (§7) and the alignment models (§8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Correlations {
    /// How the one-sigma errors were estimated.
    pub errors: ErrorEstimate,
    /// The shear method of the TTT spins.
    pub ttt_method: String,
    /// The separation (Mpc/h) whose bin fixes the models' amplitude a.
    pub fit_radius: f64,
    /// The linear spectra behind the models.
    pub spectrum: SpectrumReport,
    /// The main selection first (Fig. 11), then the spec's further selections (Fig. 12).
    pub sets: Vec<CorrelationSet>,
}

/// The analytic spectrum (if any) and the one measured from the IC displacements, both as
/// linear z = 0 spectra.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpectrumReport {
    /// The analytic spectrum; `null` when neither the spec nor the metadata give one.
    pub analytic: Option<PowerSpectrum>,
    /// Where it came from: `spec` or `metadata`.
    pub analytic_source: Option<String>,
    /// The snapshot whose displacements S = x − q were measured.
    pub measured_from: String,
    /// The grid the displacements were measured on, per side.
    pub grid: usize,
    /// The measured δ = −∇·S spectrum in bins of 0.1 dex in k, grown to z = 0.
    pub bins: Vec<SpectrumBin>,
}

/// One bin of the measured spectrum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpectrumBin {
    /// Mode-weighted mean |k|, h/Mpc.
    pub k: f64,
    /// Modes (wave vectors k ≠ 0 of the grid) in the bin.
    pub modes: usize,
    /// Mean measured P(k), (Mpc/h)³ at z = 0.
    pub measured: f64,
    /// The analytic P at the bin's k, when there is an analytic spectrum.
    pub analytic: Option<f64>,
}

/// The correlations of one halo selection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorrelationSet {
    /// The snapshot where the haloes were selected.
    pub selection: String,
    /// The paper's figure: `11` for the main selection, `12` for further ones.
    pub figure: String,
    /// The size cut, min < N_bound ≤ max.
    pub min_particles: usize,
    /// Its upper end; `null` for none.
    pub max_particles: Option<usize>,
    /// Haloes selected.
    pub haloes: usize,
    /// Mass of the top-hat smoothing of ξ_M, σ_M (M☉/h).
    pub smoothing_mass: f64,
    /// Its Lagrangian radius, Mpc/h.
    pub smoothing_radius: f64,
    /// `true_ic`, `true_select`, `ttt_lagrangian`, `ttt_select`, in that order.
    pub variants: Vec<CorrelationVariant>,
    /// One per spectrum source: `analytic` (when there is one), then `measured`.
    pub models: Vec<AlignmentModel>,
    /// a = 2 − 6⟨L̂ᵀT̂²L̂⟩ for each kind of spin and each shear method.
    pub direct: Vec<DirectEstimate>,
}

/// η and η₂ of one choice of spins and positions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorrelationVariant {
    /// `true_ic`, `true_select`, `ttt_lagrangian` or `ttt_select`.
    pub name: String,
    /// Which spins: `true` at a snapshot label, or `ttt`.
    pub spins: String,
    /// Which positions: a snapshot label, or `lagrangian` (q̄).
    pub positions: String,
    /// Haloes with a spin.
    pub haloes: usize,
    /// The separation bins.
    pub bins: Vec<CorrelationBin>,
}

/// The models of §8 for one spectrum source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlignmentModel {
    /// `analytic` or `measured`.
    pub source: String,
    /// σ_M: rms of the smoothed linear density at z = 0.
    pub sigma_m: f64,
    /// ξ_M, J₃, J₅ (z = 0) and η₂/a² of each model at the bin centres.
    pub at_bins: Vec<ModelPoint>,
    /// The same on 48 log-spaced separations across the bins, for plotting.
    pub curve: Vec<ModelPoint>,
    /// a fitted to each variant's η₂ in the bin of `fit_radius`, for each model.
    pub fits: Vec<AmplitudeFit>,
}

/// a fitted so that a² × model = measured η₂ in one bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AmplitudeFit {
    /// The variant fitted.
    pub variant: String,
    /// `catelan_porciani` (eq. 19 as derived by Wick's theorem), `catelan_porciani_printed`
    /// (eq. 19 as the paper prints it, two coefficients off) or `lee_pen` (eq. 18).
    pub model: String,
    /// The bin centre, Mpc/h.
    pub r: f64,
    /// The measured η₂ there and its error.
    pub eta2: Option<f64>,
    /// Its one-sigma error.
    pub eta2_error: Option<f64>,
    /// a and its one-sigma range.
    pub amplitude: FittedAmplitude,
}

/// a estimated directly from the spin–shear alignment (eq. 15).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DirectEstimate {
    /// `true_ic`, `true_select` or `ttt`.
    pub spins: String,
    /// The shear method of T.
    pub shear: String,
    /// a, its standard error, the haloes used; `null` without haloes.
    pub amplitude: Option<DirectAmplitude>,
}
