//! `ttt bench`: time the halo finder's stages on a real snapshot, separately from reading it.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use serde_json::json;
use ttt_core::halo::fof::{FofParams, LinkingLength, find_groups};
use ttt_core::halo::unbind::UnbindParams;
use ttt_core::halo::{HaloParams, SizeCut, find_haloes};
use ttt_core::progress::NoProgress;

use super::UnitArgs;
use crate::inputs::{LoadedSnapshot, load_named_snapshot};

/// Parameters of `ttt bench`.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// The snapshot to run on.
    pub snapshot: PathBuf,
    /// Linking length in units of the mean spacing.
    #[arg(long, default_value_t = 0.2)]
    pub b: f64,
    /// Also time the whole catalogue (FoF plus the unbinding of every group).
    #[arg(long)]
    pub unbind: bool,
    /// Repeat the FoF this many times and report each.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
}

/// Runs `ttt bench` and prints its timings as JSON.
///
/// # Errors
/// An unreadable snapshot or bad parameters.
pub fn run_bench(args: &BenchArgs) -> anyhow::Result<serde_json::Value> {
    let started = Instant::now();
    let LoadedSnapshot {
        mut snap,
        cosmo,
        softening,
        ..
    } = load_named_snapshot(
        &args.snapshot,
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
    let mut n_groups = 0;
    for _ in 0..args.repeat.max(1) {
        let t = Instant::now();
        let groups = find_groups(&snap.pos, &snap.ids, snap.box_mpc_h, &fof, &NoProgress)?;
        fof_s.push(t.elapsed().as_secs_f64());
        n_groups = groups.len();
    }
    let mut doc = json!({
        "snapshot": args.snapshot.display().to_string(),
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
