//! `ttt analyze`: the whole tidal-torque analysis of labelled snapshots, as one result document,
//! and Tables 1 and 2 in the paper's layout.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use ttt_core::analysis::document::Correlations;
use ttt_core::analysis::spec::JobSpec;
use ttt_core::analysis::{AnalysisResult, run};
use ttt_core::correlation::ErrorEstimate;
use ttt_core::progress::NoProgress;

use super::UnitArgs;
use super::haloes::TerminalProgress;
use crate::inputs::{Files, InputSet, Inputs, Labelled};

/// Parameters of `ttt analyze`.
#[derive(Debug, Clone, Args)]
pub struct AnalyzeArgs {
    /// A labelled snapshot, `LABEL=PATH` (e.g. `z50=snap_000`); repeat for every snapshot.
    /// Labels of the form `z<number>` give the tables their nominal redshifts.
    #[arg(long = "snapshot", value_name = "LABEL=PATH", required = true, value_parser = parse_labelled)]
    pub snapshots: Vec<(String, PathBuf)>,
    /// A labelled halo catalogue, `LABEL=PATH` (a GADGET-4 FoF/SUBFIND `fof_subhalo_tab`,
    /// format 1, 2 or HDF5; Rockstar's binary `halos_<snap>.<chunk>.bin`; AHF's
    /// `.AHF_halos`/`.AHF_particles` pair; VELOCIraptor's HDF5 or ASCII set, named by any of
    /// its files; an HBT+ or HBT-HERONS `SubSnap`), for a spec with
    /// `haloes.source = "catalogue"`.
    #[arg(long = "catalogue", value_name = "LABEL=PATH", value_parser = parse_labelled)]
    pub catalogues: Vec<(String, PathBuf)>,
    /// The job spec (JSON; `openapi/job-spec.schema.json`); the paper's analysis without it.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    /// Comoving Plummer softening in Mpc/h (overrides the spec and the metadata).
    #[arg(long)]
    pub softening: Option<f64>,
    /// The Gadget particle type to use (dark matter is 1).
    #[arg(long, default_value_t = 1)]
    pub particle_type: usize,
    #[command(flatten)]
    pub units: UnitArgs,
    /// Where to write the result document (JSON); standard output without it, unless
    /// `--tables`, `--haloes-csv` or `--haloes-hdf5` is given.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the per-halo records as CSV (`-`: standard output), columns named as the
    /// service's `/haloes?format=csv` names them.
    #[arg(long, value_name = "FILE")]
    pub haloes_csv: Option<PathBuf>,
    /// Also write the per-halo records as HDF5, as the service's `/haloes.hdf5`.
    #[arg(long, value_name = "FILE")]
    pub haloes_hdf5: Option<PathBuf>,
    /// Print Tables 1 and 2 in the paper's layout.
    #[arg(long)]
    pub tables: bool,
    /// Print seconds per stage (reading, halo finding, proto-haloes, top-hat …) to stderr.
    #[arg(long)]
    pub timings: bool,
}

fn parse_labelled(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((label, path)) if !label.is_empty() && !path.is_empty() => {
            Ok((label.to_string(), PathBuf::from(path)))
        }
        _ => Err(format!("expected LABEL=PATH, not {s:?}")),
    }
}

/// Reads the spec file, with errors that name the field.
///
/// # Errors
/// An unreadable file or an invalid spec.
pub fn read_spec(path: &Path) -> anyhow::Result<JobSpec> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    JobSpec::from_json(&text).with_context(|| format!("{}", path.display()))
}

/// Seconds spent reading and in each stage of one analysis.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Timings {
    /// Reading the snapshots and catalogues.
    pub read_seconds: f64,
    /// Their SHA-256 (the provenance).
    pub sha256_seconds: f64,
    /// Each stage's seconds, from its first to its last progress report, in order.
    pub stages: Vec<(String, f64)>,
    /// The analysis after reading.
    pub analysis_seconds: f64,
    /// Everything.
    pub total_seconds: f64,
}

/// Loads the snapshots of `args`, runs the analysis, and returns the document (printing the
/// timings to stderr with `--timings`).
///
/// # Errors
/// Unreadable snapshots, an invalid spec, or an analysis error (all named).
pub fn analyze(spec: JobSpec, args: &AnalyzeArgs) -> anyhow::Result<AnalysisResult> {
    let (result, t) = analyze_timed(spec, args)?;
    if args.timings {
        eprintln!("read {:.2} s", t.read_seconds);
        eprintln!("sha256 {:.2} s", t.sha256_seconds);
        for (stage, s) in &t.stages {
            eprintln!("{stage} {s:.2} s");
        }
        eprintln!(
            "analysis {:.2} s, total {:.2} s",
            t.analysis_seconds, t.total_seconds
        );
    }
    Ok(result)
}

/// [`analyze`], returning the timings.
///
/// # Errors
/// As [`analyze`].
pub fn analyze_timed(
    mut spec: JobSpec,
    args: &AnalyzeArgs,
) -> anyhow::Result<(AnalysisResult, Timings)> {
    if let Some(eps) = args.softening {
        spec.haloes.softening = Some(eps);
    }
    spec.validate()?;
    let progress = TerminalProgress::new();
    let started = std::time::Instant::now();
    let labelled = |list: &[(String, PathBuf)]| -> Vec<Labelled> {
        list.iter()
            .map(|(label, path)| Labelled {
                label: label.clone(),
                files: Files::Path(path.clone()),
            })
            .collect()
    };
    let (snapshots, catalogues) = (labelled(&args.snapshots), labelled(&args.catalogues));
    let set = InputSet {
        snapshots: &snapshots,
        catalogues: &catalogues,
        particle_type: args.particle_type,
        units: &|base| args.units.to_units(base),
    };
    // Reading is timed apart (`read`, `sha256`), not as a stage of the analysis, though the
    // analysis reads the particles as it goes.
    let Inputs {
        snapshots,
        context,
        read_s,
        hash_s,
    } = crate::inputs::load(&set, &NoProgress)?;
    let analysing = std::time::Instant::now();
    let result = run(&snapshots, &spec, &context, &progress)?;
    let particles_s = snapshots.read_seconds();
    let timings = Timings {
        read_seconds: read_s + particles_s,
        sha256_seconds: hash_s,
        // `reading` is reported as the analysis reads, between its stages: timed apart.
        stages: progress
            .timings()
            .into_iter()
            .filter(|(stage, _)| stage != "reading")
            .collect(),
        analysis_seconds: analysing.elapsed().as_secs_f64() - particles_s,
        total_seconds: started.elapsed().as_secs_f64(),
    };
    Ok((result, timings))
}

/// Runs `ttt analyze`.
///
/// # Errors
/// As [`analyze`], or an unwritable output.
pub fn run_analyze(args: &AnalyzeArgs) -> anyhow::Result<()> {
    let spec = match &args.spec {
        Some(path) => read_spec(path)?,
        None => JobSpec::default(),
    };
    // Refused again by the core, but only after every snapshot is read: fail fast here.
    let mut seen = std::collections::BTreeSet::new();
    for (label, _) in &args.snapshots {
        if !seen.insert(label) {
            bail!("--snapshot {label}=…: the label is given twice");
        }
    }
    let result = analyze(spec, args)?;
    let text = serde_json::to_string_pretty(&result)? + "\n";
    let other_output = args.tables || args.haloes_csv.is_some() || args.haloes_hdf5.is_some();
    match &args.out {
        Some(path) => std::fs::write(path, &text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None if !other_output => super::print_text(&text)?,
        None => {}
    }
    if args.haloes_csv.is_some() || args.haloes_hdf5.is_some() {
        // The tables come from the document as the service stores it, so both name and
        // format every column the same way.
        let doc: serde_json::Value = serde_json::from_str(&text)?;
        let records = doc["haloes"].as_array().map_or(&[][..], Vec::as_slice);
        if let Some(path) = &args.haloes_csv {
            let csv = crate::tabular::records_csv(records, &crate::tabular::halo_order());
            if path.as_os_str() == "-" {
                super::print_text(&csv)?;
            } else {
                std::fs::write(path, csv)
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
        }
        if let Some(path) = &args.haloes_hdf5 {
            let bytes = crate::tabular::haloes_hdf5(
                records,
                &crate::tabular::document_attributes(&doc, None),
            )?;
            std::fs::write(path, bytes)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
    }
    if args.tables {
        super::print_text(&format_tables(&result))?;
    }
    Ok(())
}

/// Tables 1 and 2 in the paper's layout (with the method and stopping rule spelt out, and the
/// NB/NB row between the ICs and the selection snapshot ×100 as in the paper).
pub fn format_tables(result: &AnalysisResult) -> String {
    let mut out = String::new();
    for table in crate::tables::paper_tables(result) {
        let _ = writeln!(out, "\n{} ({} haloes)", table.title, result.haloes.len());
        let _ = write!(
            out,
            "{:<12} {:<22} {:>7} {:>5} {:>5}",
            "Comparison", "method", "z", "stop", "Fig."
        );
        for heading in crate::tables::VALUE_HEADINGS {
            let _ = write!(out, " {heading:>8}");
        }
        out.push('\n');
        for line in &table.lines {
            if line.starts_block {
                out.push('\n');
            }
            let _ = write!(
                out,
                "{:<12} {:<22} {:>7} {:>5} {:>5}",
                line.comparison, line.method, line.z, line.stop, line.figure
            );
            for v in line.values {
                let _ = write!(out, " {:>8.*}", table.digits, v);
            }
            out.push('\n');
        }
        for note in &table.notes {
            let _ = writeln!(out, "\nNote: {note}");
        }
    }
    if !result.stopping.is_empty() {
        let _ = writeln!(out, "\nStopping fractions (t_TTT = f · t_x)");
        for s in &result.stopping {
            let f = s
                .fraction
                .map_or_else(|| "not reachable".into(), |f| format!("{f:.3}"));
            let how = if s.calibrated { "calibrated" } else { "given" };
            let z = s
                .z_stop
                .map_or_else(String::new, |z| format!(", i.e. z = {z:.2}"));
            let _ = writeln!(
                out,
                "  {:<13} {:<5} f = {f} ({how}{z}); {} haloes grow until selection",
                s.method, s.rule, s.n_until_selection
            );
        }
    }
    if let Some(c) = &result.correlations {
        format_correlations(&mut out, c);
    }
    for w in &result.warnings {
        let _ = writeln!(out, "warning: {w}");
    }
    out
}

/// `value ± error`, or `-` without pairs.
fn with_error(v: Option<f64>, e: Option<f64>) -> String {
    match (v, e) {
        (Some(v), Some(e)) => format!("{v:+.3} ± {e:.3}"),
        (Some(v), None) => format!("{v:+.3}"),
        _ => "-".into(),
    }
}

/// §§7–8: η, η₂ per selection and variant, the fitted and direct amplitudes a.
fn format_correlations(out: &mut String, c: &Correlations) {
    let errors = match c.errors {
        ErrorEstimate::Jackknife { side } => format!("jackknife over {side}³ sub-volumes"),
        ErrorEstimate::Bootstrap { samples, .. } => format!("bootstrap of {samples} resamplings"),
    };
    for set in &c.sets {
        let cut = match set.max_particles {
            Some(max) => format!("{} < N ≤ {max}", set.min_particles),
            None => format!("N > {}", set.min_particles),
        };
        let _ = writeln!(
            out,
            "\nSpin–spin correlations, Fig. {}: {} haloes selected at {} ({cut}); {errors}; \
             TTT spins by {}",
            set.figure, set.haloes, set.selection, c.ttt_method
        );
        for (name, eta2) in [("η(r) = ⟨L̂·L̂′⟩", false), ("η₂(r) = ⟨(L̂·L̂′)²⟩ − 1/3", true)]
        {
            let _ = writeln!(out, "{name}");
            let _ = write!(out, "{:>7}", "r");
            for v in &set.variants {
                let _ = write!(out, " {:>24}", v.name);
            }
            out.push('\n');
            for (b, _) in set.variants[0].bins.iter().enumerate() {
                let _ = write!(out, "{:>7.2}", set.variants[0].bins[b].r);
                for v in &set.variants {
                    let bin = &v.bins[b];
                    let cell = if eta2 {
                        with_error(bin.eta2, bin.eta2_error)
                    } else {
                        with_error(bin.eta, bin.eta_error)
                    };
                    let _ = write!(out, " {:>16} [{:>5}]", cell, bin.pairs);
                }
                out.push('\n');
            }
        }
        let _ = writeln!(
            out,
            "Models: top-hat smoothing at M = {:.3e} M☉/h (R = {:.2} Mpc/h); a fitted to η₂ at \
             r = {} Mpc/h (68 % range)",
            set.smoothing_mass, set.smoothing_radius, c.fit_radius
        );
        for m in &set.models {
            for model in ["catelan_porciani", "catelan_porciani_printed", "lee_pen"] {
                let _ = write!(
                    out,
                    "  {:<9} σ_M = {:.3}  {:<24}",
                    m.source, m.sigma_m, model
                );
                for f in m.fits.iter().filter(|f| f.model == model) {
                    let a = &f.amplitude;
                    let cell = match (a.a, a.a_low, a.a_high) {
                        (Some(a), Some(lo), Some(hi)) => {
                            format!("{a:.2} (+{:.2} −{:.2})", hi - a, a - lo)
                        }
                        (Some(a), _, _) => format!("{a:.2}"),
                        (None, _, Some(hi)) => format!("< {hi:.2}"),
                        _ => "-".into(),
                    };
                    let _ = write!(out, " {}: {cell}", f.variant);
                }
                out.push('\n');
            }
        }
        let _ = writeln!(
            out,
            "Direct a = 2 − 6⟨L̂ᵀT̂²L̂⟩ (eq. 15), by spins and shear method"
        );
        for d in &set.direct {
            let cell = d.amplitude.map_or_else(
                || "-".into(),
                |a| format!("{:+.3} ± {:.3} ({} haloes)", a.a, a.error, a.haloes),
            );
            let _ = writeln!(out, "  {:<12} {:<13} {cell}", d.spins, d.shear);
        }
    }
}
