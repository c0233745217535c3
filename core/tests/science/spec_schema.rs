//! Keeps `openapi/job-spec.schema.json` in step with the serde types of the job spec: the schema
//! accepts exactly the specs `JobSpec::from_json` accepts (but for a short, explicit list: rules
//! JSON Schema cannot express, and serde quirks that make `from_json` laxer than the types say),
//! its defaults are the Rust defaults, and it names exactly the fields and enum values the Rust
//! types have, so a field added on one side only fails here.

use std::collections::BTreeSet;

use serde_json::{Value, json};
use ttt_core::analysis::spec::{
    BinSpec, CatalogueObjects, CollapseMass, CollapseSpec, CollapseWindow, CorrelationSpec,
    CosmologySpec, ExecutionSpec, Fraction, HaloSource, HaloSpec, HeaderCosmology, JobSpec,
    LagrangianSpec, ResourceSpec, SelectionSpec, ShearMethod, SnapshotRoles, SpectrumSpec,
    StoppingRule, StoppingSpec, SubsampleSpec, TophatEvaluationSpec, TophatSpec,
};
use ttt_core::correlation::ErrorEstimate;
use ttt_core::spectrum::Transfer;

const SCHEMA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../openapi/job-spec.schema.json"
);

fn schema() -> Value {
    let text = std::fs::read_to_string(SCHEMA).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn validator() -> jsonschema::Validator {
    jsonschema::draft202012::new(&schema()).unwrap()
}

/// Whether `JobSpec::from_json` accepts the spec, as the text a client would send.
fn rust_accepts(spec: &Value) -> Result<JobSpec, String> {
    JobSpec::from_json(&serde_json::to_string(spec).unwrap()).map_err(|e| e.to_string())
}

/// JSON equality as JSON Schema's `const` and `default` mean it: `30` equals `30.0`.
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x.as_f64() == y.as_f64(),
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

/// The paper's spec, as in the issue that asked for the job spec.
fn paper_spec() -> Value {
    json!({
        "snapshots": {"ic": "z50", "select": "z0", "others": ["z3", "z1.2", "z0.6", "z0.2"]},
        "haloes": {"linking_length": 0.2, "min_particles": 100, "max_particles": 3000, "unbind": true},
        "lagrangian": {"kind": "lattice"},
        "shear_methods": ["tophat", "fit_total", "fit_external"],
        "third_order": true,
        "stopping": [
            {"rule": "turnaround", "fraction": "calibrate"},
            {"rule": "first_axis", "fraction": "calibrate"},
            {"rule": "fixed", "fraction": "calibrate"}
        ]
    })
}

/// Specs both sides accept.
fn valid_specs() -> Vec<(&'static str, Value)> {
    vec![
        ("empty", json!({})),
        ("paper", paper_spec()),
        ("ic alone", json!({"snapshots": {"ic": "z50"}})),
        ("select alone", json!({"snapshots": {"select": "z0"}})),
        (
            "others alone",
            json!({"snapshots": {"others": ["z3", "z1.2"]}}),
        ),
        ("no others", json!({"snapshots": {"others": []}})),
        ("no resources stated", json!({"resources": null})),
        ("empty resources", json!({"resources": {}})),
        (
            "every resource",
            json!({"resources": {"memory": "24GiB", "cpus": 8, "time": "1-12:00:00"}}),
        ),
        (
            "memory in bytes and minutes",
            json!({"resources": {"memory": "134217728", "time": "90"}}),
        ),
        ("hours of time", json!({"resources": {"time": "12:00:00"}})),
        ("split in three", json!({"execution": {"split": 3}})),
        ("not split", json!({"execution": {}})),
        ("no execution stated", json!({"execution": null})),
        (
            "null roles",
            json!({"snapshots": {"ic": null, "select": null, "others": null}}),
        ),
        ("empty haloes", json!({"haloes": {}})),
        (
            "linking length",
            json!({"haloes": {"linking_length": 0.28}}),
        ),
        ("min_particles", json!({"haloes": {"min_particles": 50}})),
        (
            "smallest min_particles",
            json!({"haloes": {"min_particles": 3}}),
        ),
        ("max_particles", json!({"haloes": {"max_particles": 101}})),
        ("no upper limit", json!({"haloes": {"max_particles": null}})),
        (
            "large haloes only",
            json!({"haloes": {"min_particles": 5000, "max_particles": null}}),
        ),
        ("no unbinding", json!({"haloes": {"unbind": false}})),
        ("no Hubble flow", json!({"haloes": {"hubble_flow": false}})),
        ("min_group", json!({"haloes": {"min_group": 2}})),
        ("softening", json!({"haloes": {"softening": 0.05}})),
        ("null softening", json!({"haloes": {"softening": null}})),
        (
            "FoF stated",
            json!({"haloes": {"source": "fof", "objects": "groups"}}),
        ),
        (
            "a catalogue's groups",
            json!({"haloes": {"source": "catalogue", "label": "fof005"}}),
        ),
        (
            "a catalogue's subhaloes, not unbound again",
            json!({"haloes": {"source": "catalogue", "label": "fof005", "objects": "subhaloes", "unbind": false}}),
        ),
        (
            "a catalogue and a further FoF selection",
            json!({"haloes": {"source": "catalogue", "label": "fof005", "linking_length": 0.2},
                   "correlations": {"selections": [{"snapshot": "z1.2", "min_particles": 99}]}}),
        ),
        ("lattice", json!({"lagrangian": {"kind": "lattice"}})),
        (
            "Lagrangian snapshot",
            json!({"lagrangian": {"kind": "snapshot", "label": "glass"}}),
        ),
        ("one method", json!({"shear_methods": ["fit_external"]})),
        (
            "methods reordered",
            json!({"shear_methods": ["fit_external", "tophat"]}),
        ),
        ("no third order", json!({"third_order": false})),
        ("no stopping", json!({"stopping": []})),
        (
            "fixed fraction",
            json!({"stopping": [{"rule": "fixed", "fraction": 0.35}]}),
        ),
        (
            "integer fraction",
            json!({"stopping": [{"rule": "turnaround", "fraction": 1}]}),
        ),
        (
            "fraction above one",
            json!({"stopping": [{"rule": "first_axis", "fraction": 2.5}]}),
        ),
        (
            "default fraction",
            json!({"stopping": [{"rule": "first_axis"}, {"rule": "fixed"}]}),
        ),
        ("exact top-hat", json!({"tophat": {"evaluation": "exact"}})),
        ("grid top-hat", json!({"tophat": {"evaluation": "grid"}})),
        ("empty top-hat", json!({"tophat": {}})),
        ("empty collapse", json!({"collapse": {}})),
        (
            "gaussian collapse",
            json!({"collapse": {"window": "gaussian", "mass": "fof"}}),
        ),
        (
            "cosmology",
            json!({"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7, "h": 0.7}}),
        ),
        (
            "open cosmology",
            json!({"cosmology": {"omega_m": 1, "omega_lambda": 0, "h": 0.5}}),
        ),
        ("null cosmology", json!({"cosmology": null})),
        (
            "headers checked",
            json!({"cosmology": {"omega_m": 1, "omega_lambda": 0, "h": 0.5, "headers": "check"}}),
        ),
        (
            "headers ignored",
            json!({"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7, "h": 0.7, "headers": "ignore"}}),
        ),
        (
            "cosmology at the lower edges",
            json!({"cosmology": {"omega_m": 0.01, "omega_lambda": -1, "h": 0.1}}),
        ),
        (
            "cosmology at the upper edges",
            json!({"cosmology": {"omega_m": 2, "omega_lambda": 2, "h": 2}}),
        ),
        ("largest softening", json!({"haloes": {"softening": 10}})),
        (
            "spectrum at the lower edges",
            json!({"correlations": {"spectrum": {"transfer": "bbks", "gamma": 0.01, "n": -2.5, "sigma8": 0.1}}}),
        ),
        (
            "spectrum at the upper edges",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 2, "n": 2, "sigma8": 3}}}),
        ),
        ("empty subsamples", json!({"subsamples": {}})),
        (
            "large_min_particles",
            json!({"subsamples": {"large_min_particles": 0}}),
        ),
        ("good angle", json!({"subsamples": {"good_angle_deg": 45}})),
        ("severe factor", json!({"subsamples": {"severe_factor": 2}})),
        (
            "good amplitude",
            json!({"subsamples": {"good_amplitude": 0.5}}),
        ),
        (
            "weak evolution",
            json!({"subsamples": {"weak_evolution": 0.1}}),
        ),
        (
            "misaligned angle",
            json!({"subsamples": {"misaligned_angle_deg": 90.5}}),
        ),
        ("no correlations", json!({"correlations": null})),
        ("empty correlations", json!({"correlations": {}})),
        (
            "correlation bins",
            json!({"correlations": {"bins": {"r_min": 0.1, "r_max": 30, "count": 20}}}),
        ),
        (
            "one bin",
            json!({"correlations": {"bins": {"count": 1}, "fit_radius": 0.3}}),
        ),
        (
            "bootstrap",
            json!({"correlations": {"errors": {"method": "bootstrap", "samples": 200, "seed": 7}}}),
        ),
        (
            "jackknife side",
            json!({"correlations": {"errors": {"method": "jackknife", "side": 2}}}),
        ),
        (
            "fit-total TTT spins",
            json!({"correlations": {"ttt_method": "fit_total"}}),
        ),
        ("fit radius", json!({"correlations": {"fit_radius": 5}})),
        (
            "smoothing mass",
            json!({"correlations": {"smoothing_mass": 1.5e11}}),
        ),
        (
            "analytic spectrum",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "sigma8": 0.51}}}),
        ),
        (
            "tilted BBKS spectrum",
            json!({"correlations": {"spectrum": {"transfer": "bbks", "gamma": 0.25, "n": 0.96, "sigma8": 0.8}}}),
        ),
        (
            "Fig. 12 selections",
            json!({"correlations": {"selections": [
                {"snapshot": "z1.2", "min_particles": 99},
                {"snapshot": "z1.2", "min_particles": 9, "max_particles": null}
            ]}}),
        ),
        ("everything", serde_json::to_value(rich_spec()).unwrap()),
    ]
}

/// Specs both sides reject.
fn invalid_specs() -> Vec<(&'static str, Value)> {
    vec![
        // Serde's derived structs would also read arrays field by field, and an internally
        // tagged unit variant would ignore stray fields; from_json refuses both.
        (
            "an unknown field of the lattice",
            json!({"lagrangian": {"kind": "lattice", "label": "ic"}}),
        ),
        ("a list for the spec", json!([])),
        (
            "an unknown resource",
            json!({"resources": {"memory": "4G", "gpus": 1}}),
        ),
        ("no CPUs", json!({"resources": {"cpus": 0}})),
        ("a split into no tasks", json!({"execution": {"split": 0}})),
        ("a split too fine", json!({"execution": {"split": 1025}})),
        ("a fractional split", json!({"execution": {"split": 1.5}})),
        (
            "an unknown execution option",
            json!({"execution": {"nodes": 4}}),
        ),
        ("CPUs as a string", json!({"resources": {"cpus": "8"}})),
        (
            "memory in parsecs",
            json!({"resources": {"memory": "6 parsecs"}}),
        ),
        ("memory as a number", json!({"resources": {"memory": 4096}})),
        ("a time of words", json!({"resources": {"time": "soon"}})),
        (
            "a time with four fields",
            json!({"resources": {"time": "1:2:3:4"}}),
        ),
        (
            "a list for the cosmology",
            json!({"cosmology": [0.3, 0.7, 0.7]}),
        ),
        ("a list for the halo options", json!({"haloes": [0.25]})),
        (
            "a radius ratio of 1",
            json!({"tophat": {"radius_ratio": 1.0}}),
        ),
        (
            "a list for the correlations",
            json!({"correlations": [0.3, 20, 12]}),
        ),
        (
            "a list for the bins",
            json!({"correlations": {"bins": [0.3, 20, 12]}}),
        ),
        (
            "a list for a selection",
            json!({"correlations": {"selections": [["z1", 10]]}}),
        ),
        // Unknown fields, at every level.
        ("unknown top-level field", json!({"bogus": 1})),
        (
            "unknown correlation field",
            json!({"correlations": {"bins_count": 12}}),
        ),
        (
            "unknown bin field",
            json!({"correlations": {"bins": {"n": 12}}}),
        ),
        (
            "unknown jackknife field",
            json!({"correlations": {"errors": {"method": "jackknife", "side": 4, "seed": 1}}}),
        ),
        (
            "unknown error method",
            json!({"correlations": {"errors": {"method": "bootstrapped", "samples": 10, "seed": 1}}}),
        ),
        (
            "jackknife without side",
            json!({"correlations": {"errors": {"method": "jackknife"}}}),
        ),
        (
            "unknown spectrum field",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "sigma8": 0.5, "h": 0.5}}}),
        ),
        (
            "unknown transfer function",
            json!({"correlations": {"spectrum": {"transfer": "eh98", "gamma": 0.21, "sigma8": 0.5}}}),
        ),
        (
            "spectrum without sigma8",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21}}}),
        ),
        (
            "unknown selection field",
            json!({"correlations": {"selections": [{"snapshot": "z1", "min_particles": 9, "min": 1}]}}),
        ),
        (
            "selection without cut",
            json!({"correlations": {"selections": [{"snapshot": "z1"}]}}),
        ),
        (
            "empty selection label",
            json!({"correlations": {"selections": [{"snapshot": "", "min_particles": 9}]}}),
        ),
        (
            "selection cut too small",
            json!({"correlations": {"selections": [{"snapshot": "z1", "min_particles": 2}]}}),
        ),
        ("zero bins", json!({"correlations": {"bins": {"count": 0}}})),
        (
            "negative r_min",
            json!({"correlations": {"bins": {"r_min": -1}}}),
        ),
        (
            "jackknife of one sub-volume",
            json!({"correlations": {"errors": {"method": "jackknife", "side": 1}}}),
        ),
        (
            "one bootstrap sample",
            json!({"correlations": {"errors": {"method": "bootstrap", "samples": 1, "seed": 1}}}),
        ),
        (
            "negative seed",
            json!({"correlations": {"errors": {"method": "bootstrap", "samples": 10, "seed": -1}}}),
        ),
        (
            "unknown TTT method",
            json!({"correlations": {"ttt_method": "tidal"}}),
        ),
        (
            "zero smoothing mass",
            json!({"correlations": {"smoothing_mass": 0}}),
        ),
        (
            "negative fit radius",
            json!({"correlations": {"fit_radius": -3}}),
        ),
        (
            "spectral index out of range",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "n": 5, "sigma8": 0.5}}}),
        ),
        (
            "zero sigma8",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "sigma8": 0}}}),
        ),
        ("unknown role", json!({"snapshots": {"initial": "z50"}})),
        (
            "misspelt halo field",
            json!({"haloes": {"linking_lenght": 0.2}}),
        ),
        (
            "unknown field of a Lagrangian snapshot",
            json!({"lagrangian": {"kind": "snapshot", "label": "glass", "glass": true}}),
        ),
        (
            "unknown stopping field",
            json!({"stopping": [{"rule": "fixed", "f": 0.5}]}),
        ),
        (
            "unknown top-hat field",
            json!({"tophat": {"method": "exact"}}),
        ),
        (
            "unknown cosmology field",
            json!({"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7, "h": 0.7, "sigma_8": 0.9}}),
        ),
        (
            "unknown subsample field",
            json!({"subsamples": {"good_angle": 30}}),
        ),
        // Wrong types.
        ("snapshots as a string", json!({"snapshots": "z0"})),
        ("null snapshots", json!({"snapshots": null})),
        ("numeric label", json!({"snapshots": {"ic": 50}})),
        ("others as a string", json!({"snapshots": {"others": "z3"}})),
        (
            "numeric other",
            json!({"snapshots": {"others": ["z3", 1.2]}}),
        ),
        ("null haloes", json!({"haloes": null})),
        (
            "linking length as a string",
            json!({"haloes": {"linking_length": "0.2"}}),
        ),
        (
            "fractional particle count",
            json!({"haloes": {"min_particles": 100.5}}),
        ),
        (
            "negative particle count",
            json!({"haloes": {"max_particles": -1}}),
        ),
        ("unbind as a string", json!({"haloes": {"unbind": "yes"}})),
        ("lagrangian as a string", json!({"lagrangian": "lattice"})),
        ("one method as a string", json!({"shear_methods": "tophat"})),
        ("third_order as a number", json!({"third_order": 1})),
        (
            "stopping as an object",
            json!({"stopping": {"rule": "fixed"}}),
        ),
        (
            "null fraction",
            json!({"stopping": [{"rule": "fixed", "fraction": null}]}),
        ),
        (
            "fraction as a numeric string",
            json!({"stopping": [{"rule": "fixed", "fraction": "0.5"}]}),
        ),
        ("top-hat as a string", json!({"tophat": "exact"})),
        (
            "nine further selections",
            json!({"correlations": {"selections": vec![json!({"snapshot": "z1"}); 9]}}),
        ),
        ("collapse as a string", json!({"collapse": "gaussian"})),
        ("collapse as an array", json!({"collapse": ["gaussian"]})),
        (
            "unknown collapse window",
            json!({"collapse": {"window": "sharp_k"}}),
        ),
        (
            "unknown collapse field",
            json!({"collapse": {"centre": "peak"}}),
        ),
        (
            "subsample angle as a string",
            json!({"subsamples": {"good_angle_deg": "30"}}),
        ),
        // Out of range.
        (
            "zero linking length",
            json!({"haloes": {"linking_length": 0}}),
        ),
        (
            "negative linking length",
            json!({"haloes": {"linking_length": -0.2}}),
        ),
        (
            "linking length of one spacing",
            json!({"haloes": {"linking_length": 1}}),
        ),
        ("too few particles", json!({"haloes": {"min_particles": 2}})),
        (
            "a catalogue without its label",
            json!({"haloes": {"source": "catalogue"}}),
        ),
        (
            "a catalogue's empty label",
            json!({"haloes": {"source": "catalogue", "label": ""}}),
        ),
        (
            "a label without a catalogue",
            json!({"haloes": {"label": "fof005"}}),
        ),
        (
            "subhaloes of FoF",
            json!({"haloes": {"objects": "subhaloes"}}),
        ),
        (
            "an unknown halo source",
            json!({"haloes": {"source": "subfind", "label": "fof005"}}),
        ),
        (
            "unknown catalogue objects",
            json!({"haloes": {"source": "catalogue", "label": "fof005", "objects": "clusters"}}),
        ),
        (
            "max_particles below any min_particles",
            json!({"haloes": {"min_particles": 3, "max_particles": 3}}),
        ),
        ("min_group of one", json!({"haloes": {"min_group": 1}})),
        ("zero softening", json!({"haloes": {"softening": 0}})),
        (
            "negative softening",
            json!({"haloes": {"softening": -0.01}}),
        ),
        (
            "empty Lagrangian label",
            json!({"lagrangian": {"kind": "snapshot", "label": ""}}),
        ),
        ("no methods", json!({"shear_methods": []})),
        (
            "a method twice",
            json!({"shear_methods": ["tophat", "tophat"]}),
        ),
        (
            "zero fraction",
            json!({"stopping": [{"rule": "fixed", "fraction": 0}]}),
        ),
        (
            "negative fraction",
            json!({"stopping": [{"rule": "turnaround", "fraction": -0.5}]}),
        ),
        (
            "massless cosmology",
            json!({"cosmology": {"omega_m": 0, "omega_lambda": 0.7, "h": 0.7}}),
        ),
        (
            "negative h",
            json!({"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7, "h": -0.7}}),
        ),
        // Absurd values once accepted.
        (
            "h of 1.7e16",
            json!({"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7, "h": 1.7e16}}),
        ),
        (
            "Ω_Λ of −1e16",
            json!({"cosmology": {"omega_m": 0.3, "omega_lambda": -1e16, "h": 0.7}}),
        ),
        (
            "Ω_m above 2",
            json!({"cosmology": {"omega_m": 2.5, "omega_lambda": 0, "h": 0.7}}),
        ),
        (
            "tiny Ω_m",
            json!({"cosmology": {"omega_m": 1e-300, "omega_lambda": 0, "h": 0.7}}),
        ),
        (
            "h below 0.1",
            json!({"cosmology": {"omega_m": 1, "omega_lambda": 0, "h": 0.05}}),
        ),
        (
            "unknown header rule",
            json!({"cosmology": {"omega_m": 1, "omega_lambda": 0, "h": 0.5, "headers": "trust"}}),
        ),
        (
            "softening of 11 Mpc/h",
            json!({"haloes": {"softening": 11}}),
        ),
        (
            "subnormal sigma8",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "sigma8": 5e-324}}}),
        ),
        (
            "sigma8 above 3",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "sigma8": 3.5}}}),
        ),
        (
            "spectral index 4.1",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "n": 4.1, "sigma8": 0.8}}}),
        ),
        (
            "spectral index −2.9",
            json!({"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "n": -2.9, "sigma8": 0.8}}}),
        ),
        (
            "Γ of 1e-300",
            json!({"correlations": {"spectrum": {"transfer": "bbks", "gamma": 1e-300, "sigma8": 0.8}}}),
        ),
        (
            "Γ above 2",
            json!({"correlations": {"spectrum": {"transfer": "bbks", "gamma": 2.5, "sigma8": 0.8}}}),
        ),
        (
            "zero good angle",
            json!({"subsamples": {"good_angle_deg": 0}}),
        ),
        (
            "good angle of 180°",
            json!({"subsamples": {"good_angle_deg": 180}}),
        ),
        (
            "severe factor of one",
            json!({"subsamples": {"severe_factor": 1}}),
        ),
        (
            "good amplitude of one",
            json!({"subsamples": {"good_amplitude": 1}}),
        ),
        (
            "zero weak evolution",
            json!({"subsamples": {"weak_evolution": 0}}),
        ),
        (
            "misaligned beyond 180°",
            json!({"subsamples": {"misaligned_angle_deg": 200}}),
        ),
        (
            "negative large_min_particles",
            json!({"subsamples": {"large_min_particles": -1}}),
        ),
        // Unknown enum values and missing required fields.
        (
            "unknown Lagrangian kind",
            json!({"lagrangian": {"kind": "glass"}}),
        ),
        ("Lagrangian without kind", json!({"lagrangian": {}})),
        (
            "Lagrangian snapshot without label",
            json!({"lagrangian": {"kind": "snapshot"}}),
        ),
        (
            "unknown method",
            json!({"shear_methods": ["tophat", "fit"]}),
        ),
        (
            "unknown stopping rule",
            json!({"stopping": [{"rule": "collapse", "fraction": 0.5}]}),
        ),
        (
            "stopping without rule",
            json!({"stopping": [{"fraction": 0.5}]}),
        ),
        (
            "calibrated, not calibrate",
            json!({"stopping": [{"rule": "fixed", "fraction": "calibrated"}]}),
        ),
        (
            "unknown evaluation",
            json!({"tophat": {"evaluation": "fft"}}),
        ),
        (
            "cosmology without h",
            json!({"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7}}),
        ),
        (
            "a rule twice",
            json!({"stopping": [{"rule": "fixed"}, {"rule": "fixed", "fraction": 0.5}]}),
        ),
        (
            "a rule twice, identically",
            json!({"stopping": [{"rule": "turnaround"}, {"rule": "turnaround"}]}),
        ),
    ]
}

/// Where the two sides knowingly differ: (case, schema accepts, `from_json` accepts, why). The
/// test fails when one stops differing, so the case can move to the shared corpus.
fn known_differences() -> Vec<(&'static str, Value, bool, bool, &'static str)> {
    vec![
        (
            "memory under 64 MiB",
            json!({"resources": {"memory": "1M"}}),
            true,
            false,
            "the 64 MiB floor of a size: only in the description",
        ),
        (
            "a time limit of zero",
            json!({"resources": {"time": "0:00"}}),
            true,
            false,
            "a positive time limit: only in the description",
        ),
        (
            "sixty seconds in a minute field",
            json!({"resources": {"time": "1:60"}}),
            true,
            false,
            "the range of each clock field: only Slurm's rules",
        ),
        (
            "a model that bounces",
            json!({"cosmology": {"omega_m": 0.1, "omega_lambda": 2, "h": 0.7}}),
            true,
            false,
            "cross-parameter rule (the model expands from a = 0): only in the description",
        ),
        (
            "max_particles not above min_particles",
            json!({"haloes": {"min_particles": 200, "max_particles": 150}}),
            true,
            false,
            "cross-field rule max_particles > min_particles: only in the description",
        ),
        (
            "min_particles above the default max_particles",
            json!({"haloes": {"min_particles": 5000}}),
            true,
            false,
            "the same rule against the default max_particles = 3000",
        ),
        (
            "an integral float for a particle count",
            json!({"haloes": {"min_particles": 100.0}}),
            true,
            false,
            "JSON Schema's `integer` is any number with zero fractional part; serde wants 100",
        ),
        (
            "r_max not above r_min",
            json!({"correlations": {"bins": {"r_min": 5, "r_max": 5}, "fit_radius": 5}}),
            true,
            false,
            "cross-field rule r_max > r_min: only in the description",
        ),
        (
            "fit radius outside the bins",
            json!({"correlations": {"fit_radius": 25}}),
            true,
            false,
            "cross-field rule r_min ≤ fit_radius < r_max: only in the description",
        ),
        (
            "TTT spins of a method not run",
            json!({"shear_methods": ["fit_total"], "correlations": {"ttt_method": "tophat"}}),
            true,
            false,
            "cross-field rule ttt_method ∈ shear_methods: only in the description",
        ),
        (
            "a linking length beside a catalogue, with no FoF selection to use it",
            json!({"haloes": {"source": "catalogue", "label": "fof005", "linking_length": 0.28}}),
            true,
            false,
            "cross-field rule on correlations.selections: only in the description",
        ),
        (
            "selection max_particles not above min_particles",
            json!({"correlations": {"selections": [{"snapshot": "z1", "min_particles": 9, "max_particles": 9}]}}),
            true,
            false,
            "cross-field rule max_particles > min_particles: only in the description",
        ),
    ]
}

/// A spec with every optional part present, so every field shows up when serialised.
fn rich_spec() -> JobSpec {
    JobSpec {
        snapshots: SnapshotRoles {
            ic: Some("z50".into()),
            select: Some("z0".into()),
            others: Some(vec!["z3".into(), "z1.2".into()]),
        },
        haloes: HaloSpec {
            source: HaloSource::Catalogue,
            label: Some("fof005".into()),
            objects: CatalogueObjects::Subhaloes,
            linking_length: 0.2,
            min_particles: 100,
            max_particles: Some(3000),
            unbind: true,
            hubble_flow: false,
            min_group: 10,
            softening: Some(0.02),
        },
        lagrangian: LagrangianSpec::Snapshot {
            label: "glass".into(),
        },
        shear_methods: vec![ShearMethod::FitTotal],
        third_order: false,
        stopping: vec![
            StoppingSpec {
                rule: StoppingRule::Turnaround,
                fraction: Fraction::Value(0.4),
            },
            StoppingSpec {
                rule: StoppingRule::Fixed,
                fraction: Fraction::Calibrate,
            },
        ],
        collapse: CollapseSpec {
            window: CollapseWindow::Gaussian,
            mass: CollapseMass::Fof,
        },
        tophat: TophatSpec {
            evaluation: TophatEvaluationSpec::Grid,
            radius_ratio: None,
        },
        cosmology: Some(CosmologySpec {
            omega_m: 0.3,
            omega_lambda: 0.7,
            h: 0.7,
            headers: HeaderCosmology::Ignore,
        }),
        subsamples: SubsampleSpec {
            large_min_particles: 500,
            good_angle_deg: 25.0,
            severe_factor: 4.0,
            good_amplitude: 0.25,
            weak_evolution: 0.1,
            misaligned_angle_deg: 45.0,
        },
        correlations: Some(CorrelationSpec {
            bins: BinSpec {
                r_min: 0.5,
                r_max: 15.0,
                count: 8,
            },
            errors: ErrorEstimate::Bootstrap {
                samples: 50,
                seed: 3,
            },
            ttt_method: Some(ShearMethod::FitTotal),
            fit_radius: 2.0,
            smoothing_mass: Some(1e11),
            spectrum: Some(SpectrumSpec {
                transfer: Transfer::Bbks,
                gamma: 0.25,
                n: 0.97,
                sigma8: 0.8,
            }),
            selections: vec![SelectionSpec {
                snapshot: "z1.2".into(),
                min_particles: 9,
                max_particles: Some(1000),
            }],
        }),
        resources: Some(ResourceSpec {
            memory: Some("24GiB".into()),
            cpus: Some(8),
            time: Some("1-12:00:00".into()),
        }),
        execution: Some(ExecutionSpec { split: 3 }),
    }
}

#[test]
fn the_schema_is_a_draft_2020_12_schema() {
    let schema = schema();
    assert_eq!(
        schema["$schema"],
        "https://json-schema.org/draft/2020-12/schema"
    );
    if let Err(e) = jsonschema::draft202012::meta::validate(&schema) {
        panic!(
            "not a valid draft 2020-12 schema: {e} at {}",
            e.instance_path()
        );
    }
    assert!(schema.get("$id").is_none(), "the schema is $id-free");
    assert!(schema["title"].is_string());
    // Its example is the paper's spec, which is also the default.
    let examples = schema["examples"].as_array().unwrap();
    assert_eq!(examples.len(), 1);
    assert_eq!(examples[0], paper_spec());
    let validator = validator();
    for example in examples {
        assert!(validator.is_valid(example));
        let parsed = rust_accepts(example).unwrap();
        let roles = SnapshotRoles::default();
        assert_eq!(
            JobSpec {
                snapshots: roles,
                ..parsed
            },
            JobSpec::default()
        );
    }
}

#[test]
fn the_schema_accepts_exactly_what_from_json_accepts() {
    let validator = validator();
    let mut wrong = Vec::new();
    let cases = valid_specs()
        .into_iter()
        .map(|(name, spec)| (name, spec, true))
        .chain(invalid_specs().into_iter().map(|(n, s)| (n, s, false)));
    for (name, spec, valid) in cases {
        let schema = validator.is_valid(&spec);
        let rust = rust_accepts(&spec);
        if schema != valid {
            let errors: Vec<String> = validator
                .iter_errors(&spec)
                .map(|e| e.to_string())
                .collect();
            wrong.push(format!("{name}: schema accepts = {schema} {errors:?}"));
        }
        if rust.is_ok() != valid {
            wrong.push(format!("{name}: from_json gives {rust:?}"));
        }
    }
    for (name, spec, schema, rust, why) in known_differences() {
        if validator.is_valid(&spec) != schema || rust_accepts(&spec).is_ok() != rust {
            wrong.push(format!(
                "{name}: no longer a known difference ({why}); move it to the shared corpus"
            ));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

/// Every object schema under `schema` (through `properties`, `items` and `oneOf`), with its path.
fn object_schemas<'a>(schema: &'a Value, path: String, out: &mut Vec<(String, &'a Value)>) {
    if let Some(props) = schema.get("properties").and_then(Value::as_object) {
        out.push((path.clone(), schema));
        for (key, sub) in props {
            object_schemas(sub, format!("{path}.{key}"), out);
        }
    }
    if let Some(items) = schema.get("items") {
        object_schemas(items, format!("{path}[]"), out);
    }
    for (i, branch) in schema
        .get("oneOf")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
        .enumerate()
    {
        object_schemas(branch, format!("{path}<{i}>"), out);
    }
}

fn required(schema: &Value) -> BTreeSet<&str> {
    schema
        .get("required")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
        .map(|r| r.as_str().unwrap())
        .collect()
}

#[test]
fn every_object_is_closed_and_every_optional_field_has_a_default() {
    let schema = schema();
    let mut objects = Vec::new();
    object_schemas(&schema, "spec".into(), &mut objects);
    assert!(objects.len() >= 9, "{}", objects.len());
    for (path, object) in objects {
        assert_eq!(object["additionalProperties"], false, "{path}");
        let required = required(object);
        for (key, sub) in object["properties"].as_object().unwrap() {
            let is_const = sub.get("const").is_some();
            let has_default = sub.get("default").is_some();
            // A deprecated field, accepted but never written, has no default to state.
            let deprecated = sub.get("deprecated") == Some(&Value::Bool(true));
            assert!(
                sub["description"].is_string() || is_const,
                "{path}.{key} has no description"
            );
            assert_eq!(
                has_default || deprecated,
                !required.contains(key.as_str()),
                "{path}.{key}: exactly the optional fields have a default"
            );
        }
    }
}

/// Walks the schema's `properties` along `value`, comparing every `default` with it.
fn check_defaults(schema: &Value, value: &Value, path: &str, checked: &mut usize) {
    let Some(props) = schema.get("properties").and_then(Value::as_object) else {
        return;
    };
    for (key, sub) in props {
        let here = format!("{path}.{key}");
        if sub.get("deprecated") == Some(&Value::Bool(true)) {
            assert!(
                sub.get("default").is_none(),
                "{here}: deprecated, so without a default"
            );
            continue;
        }
        // serde leaves out a field that is null by default and null (`skip_serializing_if`).
        let null_default = sub.get("default") == Some(&Value::Null);
        let actual = value
            .get(key)
            .or(null_default.then_some(&Value::Null))
            .unwrap_or_else(|| panic!("{here}: not in the Rust default"));
        if let Some(default) = sub.get("default") {
            assert!(
                same(default, actual),
                "{here}: schema default {default}, Rust default {actual}"
            );
            *checked += 1;
        }
        if actual.is_object() {
            check_defaults(sub, actual, &here, checked);
        }
    }
}

#[test]
fn the_schema_defaults_are_the_rust_defaults() {
    let schema = schema();
    let default = serde_json::to_value(JobSpec::default()).unwrap();
    let mut checked = 0;
    check_defaults(&schema, &default, "spec", &mut checked);
    // 13 top-level fields, 3 roles, 10 halo fields, 2 collapse fields, 1 top-hat field,
    // 6 thresholds, 7 correlation fields and 3 bin fields.
    assert_eq!(checked, 45);
    assert_eq!(
        schema["properties"]["haloes"]["properties"]["linking_length"]["default"],
        0.2
    );

    // Inside a list item the default is what serde fills in for an omitted field.
    let item = &schema["properties"]["stopping"]["items"]["properties"];
    let parsed = rust_accepts(&json!({"stopping": [{"rule": "fixed"}]})).unwrap();
    let filled = serde_json::to_value(parsed.stopping[0]).unwrap();
    assert!(same(&item["fraction"]["default"], &filled["fraction"]));
    assert_eq!(
        filled["fraction"],
        serde_json::to_value(Fraction::default()).unwrap()
    );
}

/// The `oneOf` branch of a tagged object, chosen by its `kind`.
fn branch<'a>(schema: &'a Value, value: &Value) -> &'a Value {
    let Some(branches) = schema.get("oneOf").and_then(Value::as_array) else {
        return schema;
    };
    let tag = tag_of(branches);
    let matching: Vec<&Value> = branches
        .iter()
        .filter(|b| b["properties"][tag]["const"] == value[tag])
        .collect();
    assert_eq!(matching.len(), 1, "{tag} {} in {branches:?}", value[tag]);
    matching[0]
}

/// The tag field of a `oneOf` of tagged objects: the property every branch fixes by `const`.
fn tag_of(branches: &[Value]) -> &str {
    let props = branches[0]["properties"].as_object().unwrap();
    let tag = props
        .iter()
        .find(|(_, p)| p.get("const").is_some())
        .map(|(k, _)| k.as_str())
        .expect("a const tag");
    assert!(
        branches
            .iter()
            .all(|b| b["properties"][tag]["const"].is_string())
    );
    tag
}

/// Walks `value` and the schema together: at every object the schema's property names are
/// exactly the keys serde writes.
fn check_keys(schema: &Value, value: &Value, path: &str, checked: &mut usize) {
    match value {
        Value::Object(map) => {
            let schema = branch(schema, value);
            let props = schema["properties"]
                .as_object()
                .unwrap_or_else(|| panic!("{path}: the schema has no properties"));
            // Deprecated fields are read, never written.
            let in_schema: BTreeSet<&String> = props
                .iter()
                .filter(|(_, p)| p.get("deprecated") != Some(&Value::Bool(true)))
                .map(|(k, _)| k)
                .collect();
            // A field null by default may be left out when null (`skip_serializing_if`).
            let in_rust: BTreeSet<&String> = props
                .iter()
                .filter(|(k, p)| {
                    map.contains_key(*k)
                        || (p.get("default") == Some(&Value::Null) && in_schema.contains(k))
                })
                .map(|(k, _)| k)
                .chain(map.keys().filter(|k| !props.contains_key(*k)))
                .collect();
            assert_eq!(in_schema, in_rust, "{path}: schema vs Rust field names");
            *checked += 1;
            for (key, v) in map {
                check_keys(&props[key], v, &format!("{path}.{key}"), checked);
            }
        }
        Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                check_keys(&schema["items"], v, &format!("{path}[{i}]"), checked);
            }
        }
        _ => {}
    }
}

#[test]
fn the_schema_names_exactly_the_rust_fields() {
    let schema = schema();
    let mut checked = 0;
    let default = serde_json::to_value(JobSpec::default()).unwrap();
    check_keys(&schema, &default, "spec", &mut checked);
    // spec, snapshots, haloes, lagrangian, 3 stopping items, collapse, tophat, subsamples,
    // correlations, bins, errors.
    assert_eq!(checked, 13);
    // The parts the default leaves out: a cosmology, a Lagrangian snapshot, a spectrum, a
    // selection, bootstrap errors, resources, an execution.
    let rich = serde_json::to_value(rich_spec()).unwrap();
    checked = 0;
    check_keys(&schema, &rich, "spec", &mut checked);
    assert_eq!(checked, 17);
    assert!(validator().is_valid(&rich));
}

/// The schema's `enum` (or `oneOf` of `const`s) at a JSON pointer, as a set.
fn enum_at(schema: &Value, pointer: &str) -> BTreeSet<String> {
    let node = schema.pointer(pointer).unwrap();
    let values: Vec<&Value> = match node.get("enum") {
        Some(e) => e.as_array().unwrap().iter().collect(),
        None => {
            let branches = node["oneOf"].as_array().unwrap();
            let tag = tag_of(branches);
            branches
                .iter()
                .map(|b| &b["properties"][tag]["const"])
                .collect()
        }
    };
    values
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect()
}

fn names<T: serde::Serialize>(all: &[T]) -> BTreeSet<String> {
    all.iter()
        .map(|v| match serde_json::to_value(v).unwrap() {
            Value::String(s) => s,
            Value::Object(o) => o["kind"].as_str().unwrap().to_owned(),
            other => panic!("{other}"),
        })
        .collect()
}

#[test]
fn the_schema_names_exactly_the_rust_enum_values() {
    // Each list is checked by an exhaustive match, so a new variant fails to compile here
    // until it is listed, and then fails the comparison until the schema has it.
    let methods = [
        ShearMethod::Tophat,
        ShearMethod::FitTotal,
        ShearMethod::FitExternal,
    ];
    for m in methods {
        match m {
            ShearMethod::Tophat | ShearMethod::FitTotal | ShearMethod::FitExternal => {}
        }
    }
    let rules = [
        StoppingRule::Turnaround,
        StoppingRule::FirstAxis,
        StoppingRule::Fixed,
    ];
    for r in rules {
        match r {
            StoppingRule::Turnaround | StoppingRule::FirstAxis | StoppingRule::Fixed => {}
        }
    }
    let evaluations = [
        TophatEvaluationSpec::Auto,
        TophatEvaluationSpec::Exact,
        TophatEvaluationSpec::Grid,
    ];
    for e in evaluations {
        match e {
            TophatEvaluationSpec::Auto
            | TophatEvaluationSpec::Exact
            | TophatEvaluationSpec::Grid => {}
        }
    }
    let kinds = [
        LagrangianSpec::Lattice {},
        LagrangianSpec::Snapshot {
            label: "glass".into(),
        },
    ];
    for k in &kinds {
        match k {
            LagrangianSpec::Lattice {} | LagrangianSpec::Snapshot { .. } => {}
        }
    }
    let windows = [CollapseWindow::Tophat, CollapseWindow::Gaussian];
    for w in windows {
        match w {
            CollapseWindow::Tophat | CollapseWindow::Gaussian => {}
        }
    }
    let masses = [CollapseMass::Bound, CollapseMass::Fof];
    for m in masses {
        match m {
            CollapseMass::Bound | CollapseMass::Fof => {}
        }
    }
    let headers = [HeaderCosmology::Check, HeaderCosmology::Ignore];
    for h in headers {
        match h {
            HeaderCosmology::Check | HeaderCosmology::Ignore => {}
        }
    }
    let schema = schema();
    assert_eq!(
        enum_at(&schema, "/properties/cosmology/properties/headers"),
        names(&headers)
    );
    assert_eq!(
        enum_at(&schema, "/properties/collapse/properties/window"),
        names(&windows)
    );
    assert_eq!(
        enum_at(&schema, "/properties/collapse/properties/mass"),
        names(&masses)
    );
    assert_eq!(
        enum_at(&schema, "/properties/shear_methods/items"),
        names(&methods)
    );
    assert_eq!(
        enum_at(&schema, "/properties/stopping/items/properties/rule"),
        names(&rules)
    );
    assert_eq!(
        enum_at(&schema, "/properties/tophat/properties/evaluation"),
        names(&evaluations)
    );
    assert_eq!(enum_at(&schema, "/properties/lagrangian"), names(&kinds));
}
