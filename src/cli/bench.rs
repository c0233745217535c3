//! `ttt bench`: time the halo finder's stages on a real snapshot, separately from reading it;
//! `ttt bench pipeline`: time a whole job on a snapshot set, stage by stage, with its peak
//! memory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde_json::json;
use ttt_core::halo::fof::{FofParams, LinkingLength, find_groups};
use ttt_core::halo::unbind::UnbindParams;
use ttt_core::halo::{HaloParams, SizeCut, find_haloes};
use ttt_core::progress::NoProgress;

use super::UnitArgs;
use crate::inputs::{LoadedSnapshot, load_named_snapshot};

/// Parameters of `ttt bench`.
#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    /// A benchmark other than the halo finder's.
    #[command(subcommand)]
    pub command: Option<BenchCommand>,
    #[command(flatten)]
    pub fof: FofBenchArgs,
}

/// The benchmarks besides the halo finder's.
#[derive(Debug, Clone, Subcommand)]
pub enum BenchCommand {
    /// Run a whole job (`ttt analyze`) on the snapshots a `manifest.json` lists (as `ttt synth`
    /// writes it), labelled z<redshift>, and print seconds per stage and the peak memory.
    Pipeline(PipelineArgs),
}

/// Parameters of `ttt bench pipeline`.
#[derive(Debug, Clone, Args)]
pub struct PipelineArgs {
    /// The directory holding `manifest.json` and its snapshots.
    pub dir: PathBuf,
    /// The job spec (JSON); the paper's analysis without it.
    #[arg(long)]
    pub spec: Option<PathBuf>,
}

/// Parameters of the halo finder's benchmark.
#[derive(Debug, Clone, Args)]
pub struct FofBenchArgs {
    /// The snapshot to run on.
    #[arg(required = true)]
    pub snapshot: Option<PathBuf>,
    /// Linking length in units of the mean spacing.
    #[arg(long, default_value_t = 0.2)]
    pub b: f64,
    /// Also time the whole catalogue (FoF plus the unbinding of every group).
    #[arg(long)]
    pub unbind: bool,
    /// Repeat the FoF this many times and report each (0 times the reading alone).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
}

/// Runs `ttt bench` and returns its timings as JSON.
///
/// # Errors
/// An unreadable snapshot or bad parameters.
pub fn run_bench(args: &BenchArgs) -> anyhow::Result<serde_json::Value> {
    match &args.command {
        Some(BenchCommand::Pipeline(p)) => run_pipeline(p),
        None => run_fof(&args.fof),
    }
}

/// The process's peak resident memory so far (bytes), from `getrusage`.
fn peak_rss_bytes() -> Option<u64> {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let ok = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0;
    // Linux reports kilobytes.
    ok.then(|| u64::try_from(usage.ru_maxrss).unwrap_or(0) * 1024)
}

fn run_pipeline(p: &PipelineArgs) -> anyhow::Result<serde_json::Value> {
    let manifest_path = p.dir.join("manifest.json");
    let text = std::fs::read_to_string(&manifest_path)
        .with_context(|| format!("reading {}", manifest_path.display()))?;
    let manifest: ttt_core::synth::Manifest = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a manifest", manifest_path.display()))?;
    let snapshots = manifest
        .outputs
        .iter()
        .map(|o| {
            let file = Path::new(&o.file);
            anyhow::ensure!(
                file.components().count() == 1 && file.file_name().is_some(),
                "{}: output file {:?} is not a plain file name",
                manifest_path.display(),
                o.file
            );
            Ok((
                format!("z{}", super::redshift_label(o.redshift)),
                p.dir.join(file),
            ))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let spec = match &p.spec {
        Some(path) => super::analyze::read_spec(path)?,
        None => ttt_core::analysis::spec::JobSpec::default(),
    };
    let args = super::analyze::AnalyzeArgs {
        snapshots,
        catalogues: Vec::new(),
        spec: p.spec.clone(),
        softening: None,
        particle_type: manifest.particle_type,
        units: UnitArgs::default(),
        out: None,
        haloes_csv: None,
        haloes_hdf5: None,
        tables: false,
        timings: false,
    };
    let (result, t) = super::analyze::analyze_timed(spec, &args)?;
    let stages: serde_json::Map<String, serde_json::Value> = t
        .stages
        .iter()
        .map(|(s, v)| (s.clone(), json!(v)))
        .collect();
    Ok(json!({
        "dir": p.dir.display().to_string(),
        "particles_per_snapshot": manifest.params.grid.pow(3),
        "snapshots": manifest.outputs.len(),
        "haloes": result.haloes.len(),
        "threads": rayon::current_num_threads(),
        "read_seconds": t.read_seconds,
        "sha256_seconds": t.sha256_seconds,
        "stage_seconds": stages,
        "analysis_seconds": t.analysis_seconds,
        "total_seconds": t.total_seconds,
        "peak_rss_bytes": peak_rss_bytes(),
    }))
}

fn run_fof(args: &FofBenchArgs) -> anyhow::Result<serde_json::Value> {
    let snapshot = args.snapshot.clone().context("a snapshot to run on")?;
    let started = Instant::now();
    let LoadedSnapshot {
        mut snap,
        cosmo,
        softening,
        ..
    } = load_named_snapshot(
        &snapshot,
        &|base| UnitArgs::default().to_units(base),
        1,
        None,
    )?;
    if !args.unbind {
        // FoF needs positions and IDs only: free the velocities so that the process's peak
        // memory measures the group finder, not the rest of the snapshot.
        snap.vel = Vec::new();
    }
    let read_s = started.elapsed().as_secs_f64();
    let fof = FofParams::new(LinkingLength::Relative(args.b), 20)?;
    let mut fof_s = Vec::new();
    let mut n_groups = None;
    for _ in 0..args.repeat {
        let t = Instant::now();
        let groups = find_groups(&snap.pos, &snap.ids, snap.box_mpc_h, &fof, &NoProgress)?;
        fof_s.push(t.elapsed().as_secs_f64());
        n_groups = Some(groups.len());
    }
    let mut doc = json!({
        "snapshot": snapshot.display().to_string(),
        "n_particles": snap.n_particles(),
        "threads": rayon::current_num_threads(),
        "read_seconds": read_s,
        "fof_seconds": fof_s,
        "fof_groups_min_20": n_groups,
    });
    if args.unbind {
        let params = HaloParams {
            fof,
            unbind: Some(UnbindParams::new(softening)),
            cut: SizeCut::PAPER,
        };
        let t = Instant::now();
        let cat = find_haloes(&snap, &cosmo, &params, &NoProgress)?;
        let total = t.elapsed().as_secs_f64();
        doc["catalogue_seconds"] = json!(total);
        doc["unbind_seconds_approx"] =
            json!(total - fof_s.iter().cloned().fold(f64::INFINITY, f64::min));
        doc["selected_haloes"] = json!(cat.haloes.len());
        doc["summary"] = serde_json::to_value(&cat.summary)?;
    }
    Ok(doc)
}
