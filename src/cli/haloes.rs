//! `ttt haloes`: friends-of-friends (or the simulation code's own groups), unbinding and the
//! size cut on snapshot files.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use serde_json::{Value, json};
use ttt_core::halo::catalogue::{CatalogueObjects, member_groups};
use ttt_core::halo::fof::{FofParams, LinkingLength};
use ttt_core::halo::unbind::UnbindParams;
use ttt_core::halo::{HaloCatalogue, HaloParams, SizeCut, find_haloes, haloes_from_groups};
use ttt_core::progress::Progress;

use super::UnitArgs;
use crate::inputs::{LoadedSnapshot, load_named_snapshot};

/// Parameters of `ttt haloes`; the defaults are the paper's.
#[derive(Debug, Clone, Args)]
pub struct HaloArgs {
    /// Snapshot files (or multi-file base names); each gets its own catalogue.
    #[arg(required = true)]
    pub snapshots: Vec<PathBuf>,
    /// Take the groups from this halo catalogue (a GADGET-4 FoF/SUBFIND `fof_subhalo_tab`,
    /// format 1, 2 or HDF5; Rockstar's binary `halos_<snap>.<chunk>.bin`; AHF's
    /// `.AHF_halos`/`.AHF_particles` pair; VELOCIraptor's HDF5 or ASCII set, named by any of
    /// its files; an HBT+ or HBT-HERONS `SubSnap`) instead of running friends-of-friends; the
    /// one snapshot given must be the group-ordered one it indexes.
    #[arg(long, conflicts_with_all = ["b", "linking_length"])]
    pub catalogue: Option<PathBuf>,
    /// With --catalogue, which of its objects are the haloes.
    #[arg(long, value_enum, default_value_t = Objects::Groups, requires = "catalogue")]
    pub objects: Objects,
    /// Linking length in units of the mean inter-particle spacing.
    #[arg(long, default_value_t = 0.2, conflicts_with = "linking_length")]
    pub b: f64,
    /// Absolute comoving linking length in Mpc/h (instead of --b).
    #[arg(long)]
    pub linking_length: Option<f64>,
    /// Keep haloes with more bound particles than this (0 and --max 0: no cut).
    #[arg(long, default_value_t = 100)]
    pub min: usize,
    /// Keep haloes with at most this many bound particles (0: no upper limit).
    #[arg(long, default_value_t = 3000)]
    pub max: usize,
    /// Keep every FoF member (n_bound = n_fof).
    #[arg(long)]
    pub no_unbind: bool,
    /// Leave the Hubble flow out of the unbinding kinetic energy.
    #[arg(long)]
    pub no_hubble_flow: bool,
    /// FoF groups with fewer members are never records.
    #[arg(long, default_value_t = 20)]
    pub min_group: usize,
    /// Comoving Plummer-equivalent softening in Mpc/h, overriding the simulation's metadata and
    /// the default (a tenth of the mean spacing).
    #[arg(long)]
    pub softening: Option<f64>,
    /// Groups larger than this get their initial potentials from a Barnes–Hut tree.
    #[arg(long, default_value_t = UnbindParams::DEFAULT_DIRECT_MAX)]
    pub direct_max: usize,
    /// Barnes–Hut opening angle (0.5: relative RMS potential error 4e-5).
    #[arg(long, default_value_t = UnbindParams::DEFAULT_OPENING_ANGLE)]
    pub opening_angle: f64,
    /// The Gadget particle type to use (dark matter is 1).
    #[arg(long, default_value_t = 1)]
    pub particle_type: usize,
    #[command(flatten)]
    pub units: UnitArgs,
    /// Include each halo's bound particle IDs.
    #[arg(long)]
    pub members: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = OutputFormat::Json)]
    pub format: OutputFormat,
    /// Where to write (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

impl HaloArgs {
    /// The paper's parameters for one snapshot.
    ///
    /// # Errors
    /// Never for a path that is valid UTF-8 or not; kept fallible for clap.
    pub fn defaults_for(snapshot: &Path) -> anyhow::Result<Self> {
        use clap::Parser;
        #[derive(Parser)]
        struct Wrapper {
            #[command(flatten)]
            args: HaloArgs,
        }
        Ok(Wrapper::try_parse_from(["haloes".as_ref(), snapshot.as_os_str()])?.args)
    }
}

/// Which objects of a simulation code's catalogue are the haloes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Objects {
    /// The FoF groups.
    Groups,
    /// The SUBFIND subhaloes.
    Subhaloes,
}

impl From<Objects> for CatalogueObjects {
    fn from(o: Objects) -> Self {
        match o {
            Objects::Groups => CatalogueObjects::Groups,
            Objects::Subhaloes => CatalogueObjects::Subhaloes,
        }
    }
}

/// How `ttt haloes` writes its catalogue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutputFormat {
    /// `{"snapshot": …, "parameters": …, "haloes": […], "summary": {…}}` (an array of them for
    /// several snapshots).
    Json,
    /// One row per halo, with a `snapshot` column.
    Csv,
}

/// Progress on standard error, only when it is a terminal; it also notes when each stage is
/// first and last reported, for `--timings`.
pub(crate) struct TerminalProgress {
    enabled: bool,
    started: std::time::Instant,
    /// (stage, first report, last report) in seconds since `started`, in order of appearance.
    stages: std::sync::Mutex<Vec<(String, f64, f64)>>,
}

impl TerminalProgress {
    /// Reports to standard error if it is a terminal.
    pub(crate) fn new() -> Self {
        Self {
            enabled: std::io::stderr().is_terminal(),
            started: std::time::Instant::now(),
            stages: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Seconds from each stage's first to its last report, in order of appearance.
    pub(crate) fn timings(&self) -> Vec<(String, f64)> {
        let stages = self.stages.lock().map(|s| s.clone()).unwrap_or_default();
        stages.into_iter().map(|(s, a, b)| (s, b - a)).collect()
    }
}

impl Progress for TerminalProgress {
    fn report(&self, stage: &str, fraction: f64) {
        let now = self.started.elapsed().as_secs_f64();
        if let Ok(mut stages) = self.stages.lock() {
            match stages.iter_mut().find(|(s, _, _)| s == stage) {
                Some(entry) => entry.2 = now,
                None => stages.push((stage.to_string(), now, now)),
            }
        }
        if self.enabled {
            eprint!("\r{stage}: {:5.1} %   ", 100.0 * fraction);
            if fraction >= 1.0 {
                eprintln!();
            }
        }
    }
}

/// One snapshot's catalogue with what it was computed from.
pub struct SnapshotHaloes {
    /// The path given.
    pub path: PathBuf,
    /// Header redshift.
    pub redshift: f64,
    /// The parameters used, as JSON.
    pub parameters: Value,
    /// The catalogue.
    pub catalogue: HaloCatalogue,
}

/// Runs `ttt haloes`.
///
/// # Errors
/// Unreadable snapshots, bad parameters (named), or an unwritable output.
pub fn run_haloes(args: &HaloArgs) -> anyhow::Result<()> {
    if args.catalogue.is_some() && args.snapshots.len() != 1 {
        bail!("--catalogue indexes one snapshot; give exactly one");
    }
    let results = args
        .snapshots
        .iter()
        .map(|p| haloes_of(p, args))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let text = match args.format {
        OutputFormat::Json => {
            let mut docs: Vec<Value> = results.iter().map(|r| to_json(r, args.members)).collect();
            let doc = if docs.len() == 1 {
                docs.remove(0)
            } else {
                Value::Array(docs)
            };
            serde_json::to_string_pretty(&doc)? + "\n"
        }
        OutputFormat::Csv => to_csv(&results),
    };
    match &args.out {
        Some(path) => {
            std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
        }
        None => super::print_text(&text),
    }
}

pub(crate) fn haloes_of(path: &Path, args: &HaloArgs) -> anyhow::Result<SnapshotHaloes> {
    let LoadedSnapshot {
        snap,
        units,
        cosmo,
        softening,
        softening_source,
    } = load_named_snapshot(
        path,
        &|base| args.units.to_units(base),
        args.particle_type,
        args.softening,
    )?;
    let linking = match args.linking_length {
        Some(l) => LinkingLength::Absolute(l),
        None => LinkingLength::Relative(args.b),
    };
    let fof = FofParams::new(linking, args.min_group)?;
    let unbind = (!args.no_unbind).then_some(UnbindParams {
        softening_mpc_h: softening,
        hubble_flow: !args.no_hubble_flow,
        direct_max: args.direct_max,
        opening_angle: args.opening_angle,
    });
    let cut = SizeCut {
        min_exclusive: args.min,
        max_inclusive: (args.max > 0).then_some(args.max),
    };
    if let Some(max) = cut.max_inclusive
        && max <= cut.min_exclusive
    {
        bail!(
            "--max {max} must exceed --min {} (or be 0 for no upper limit)",
            cut.min_exclusive
        );
    }
    let params = HaloParams { fof, unbind, cut };
    let progress = TerminalProgress::new();
    let catalogue = match &args.catalogue {
        None => find_haloes(&snap, &cosmo, &params, &progress)
            .with_context(|| format!("{}: finding haloes", path.display()))?,
        Some(cat_path) => {
            let (cat, _) = crate::catalogues::open_catalogue(cat_path)?;
            let groups = member_groups(
                &cat,
                args.objects.into(),
                &snap,
                units.length_mpc_h,
                args.min_group,
            )
            .with_context(|| format!("{} with {}", cat_path.display(), path.display()))?;
            haloes_from_groups(
                &snap,
                &groups.groups,
                &groups.numbers,
                &cosmo,
                &params,
                &progress,
            )
            .with_context(|| format!("{}: unbinding the catalogue's groups", path.display()))?
        }
    };
    let source = match &args.catalogue {
        None => json!("fof"),
        Some(p) => json!({
            "catalogue": p.display().to_string(),
            "objects": CatalogueObjects::from(args.objects),
        }),
    };
    let parameters = json!({
        "source": source,
        "linking_length": match linking {
            LinkingLength::Relative(b) => json!({"b": b}),
            LinkingLength::Absolute(l) => json!({"mpc_h": l}),
        },
        "linking_length_mpc_h": fof.absolute_length(snap.n_particles(), snap.box_mpc_h),
        "min_group": fof.min_group(),
        "unbind": unbind.is_some(),
        "hubble_flow": unbind.map(|u| u.hubble_flow),
        "softening_mpc_h": unbind.map(|u| u.softening_mpc_h),
        "softening_source": unbind.map(|_| softening_source),
        "cut": {"min_exclusive": cut.min_exclusive, "max_inclusive": cut.max_inclusive},
        "particle_type": args.particle_type,
        "units": units,
        "cosmology": cosmo,
    });
    Ok(SnapshotHaloes {
        path: path.to_path_buf(),
        redshift: snap.redshift,
        parameters,
        catalogue,
    })
}

pub(crate) fn to_json(r: &SnapshotHaloes, members: bool) -> Value {
    let mut haloes = serde_json::to_value(&r.catalogue.haloes).unwrap_or(Value::Null);
    if !members && let Value::Array(list) = &mut haloes {
        for h in list {
            if let Value::Object(o) = h {
                o.remove("members");
            }
        }
    }
    json!({
        "snapshot": {"path": r.path.display().to_string(), "redshift": r.redshift},
        "parameters": r.parameters,
        "haloes": haloes,
        "summary": r.catalogue.summary,
    })
}

/// One row per halo after a `snapshot` column, named as the JSON's fields are (and as the
/// result document's records: `x`, `l_true`, …), through the same writer as the service's CSV.
fn to_csv(results: &[SnapshotHaloes]) -> String {
    let records: Vec<Value> = results
        .iter()
        .flat_map(|r| {
            let snapshot = Value::from(r.path.display().to_string());
            let haloes = to_json(r, false)["haloes"]
                .as_array()
                .cloned()
                .unwrap_or_default();
            crate::tabular::with_context(&[("snapshot", snapshot)], &haloes)
        })
        .collect();
    crate::tabular::records_csv(
        &records,
        &[
            "snapshot",
            "id",
            "n_fof",
            "n_bound",
            "mass",
            "x",
            "v",
            "l_true",
            "lambda_prime",
            "removed_fraction",
            "unbinding_converged",
        ],
    )
}
