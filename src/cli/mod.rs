//! The `ttt` command line: one clap definition, one function per subcommand.

mod analyze;
mod bench;
mod demo;
mod haloes;
mod remote;
mod serve;
mod synth;
mod token;

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use ttt_core::snapshot::{SnapshotUnits, VelocityConvention};

pub use analyze::{AnalyzeArgs, format_tables};
pub use bench::BenchArgs;
pub use haloes::HaloArgs;
pub use remote::{RemoteArgs, RemoteCommand, SimulationsCommand, redshift_label};
pub use serve::ServeArgs;
pub use synth::{SynthArgs, write_universe};
pub use token::{DataArg, TokenCommand};

/// Tidal-torque theory, tested on N-body simulations (Porciani, Dekel & Hoffman 2002).
#[derive(Debug, Parser)]
#[command(name = "ttt", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Build a τCDM demo universe: Zel'dovich ICs evolved by a particle-mesh code, written as
    /// Gadget snapshots with a manifest.json.
    Synth(SynthArgs),
    /// Build the default demo universe, run the whole analysis on it and print Tables 1 and 2.
    Demo {
        /// Where to write it.
        #[arg(long, default_value = "demo-universe")]
        dir: PathBuf,
    },
    /// Find haloes: periodic friends-of-friends, iterative unbinding, and the size cut (§3).
    Haloes(HaloArgs),
    /// Run the whole tidal-torque analysis (haloes, proto-haloes, the three shear methods,
    /// stopping rules, Tables 1 and 2, histograms, evolution, subsamples) on labelled snapshots.
    Analyze(AnalyzeArgs),
    /// Time the halo finder on a snapshot (FoF alone, and with --unbind the whole catalogue).
    Bench(BenchArgs),
    /// Print the header and a summary of snapshots (Gadget binary or HDF5) as JSON (an array for
    /// several).
    Inspect {
        /// Snapshot files, or the base name of a multi-file snapshot (`snap_005` for
        /// `snap_005.0`, `snap_005.1`, … or `snap_005.0.hdf5`, …).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// The particle type to summarise (Gadget types 0–5; dark matter is 1).
        #[arg(long)]
        particle_type: Option<usize>,
        #[command(flatten)]
        units: UnitArgs,
    },
    /// Run the HTTP batch-analysis service (API v1, OpenAPI at /openapi.json) until SIGTERM or
    /// Ctrl-C.
    Serve(ServeArgs),
    /// Manage the service's API tokens (works on the database; no server needed).
    Token {
        /// What to do.
        #[command(subcommand)]
        command: TokenCommand,
    },
    /// Drive a running `ttt serve` over HTTP: create simulations, upload snapshots, submit and
    /// wait for jobs, read tables, results and figures.
    Remote(RemoteArgs),
    /// The service's job processes (started by `ttt serve`, not by hand).
    #[command(hide = true)]
    Job {
        /// What to do.
        #[command(subcommand)]
        command: JobCommand,
    },
}

/// `ttt job`.
#[derive(Debug, Subcommand)]
pub enum JobCommand {
    /// Run the job whose inputs are in DIR/input.json; write DIR/result.json and report on
    /// stdout as JSON lines.
    Run {
        /// The job directory.
        dir: PathBuf,
        /// Threads of the analysis.
        #[arg(long)]
        threads: Option<usize>,
        /// Of a split job: run this task's share of the per-halo stage (0-based).
        #[arg(long, requires = "tasks")]
        task: Option<u32>,
        /// Of a split job: the number of tasks.
        #[arg(long)]
        tasks: Option<u32>,
        /// Of a split job: combine every task's records into the document.
        #[arg(long, requires = "tasks", conflicts_with = "task")]
        combine: bool,
    },
}

/// Runs one parsed command line.
///
/// # Errors
/// Whatever the subcommand reports, with the path or parameter it concerns.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Synth(args) => {
            let manifest = synth::run_synth(&args)?;
            print_json(&manifest)
        }
        Command::Demo { dir } => demo::run_demo(dir),
        Command::Haloes(args) => haloes::run_haloes(&args),
        Command::Analyze(args) => analyze::run_analyze(&args),
        Command::Bench(args) => print_json(&bench::run_bench(&args)?),
        Command::Inspect {
            files,
            particle_type,
            units,
        } => {
            let units = units.to_units(SnapshotUnits::default())?;
            let value = crate::inspect::run_inspect_with_units(&files, &units, particle_type)?;
            print_json(&value)
        }
        Command::Serve(args) => serve::run_serve(&args),
        Command::Token { command } => token::run_token(&command),
        Command::Remote(args) => remote::run_remote(&args),
        Command::Job {
            command:
                JobCommand::Run {
                    dir,
                    threads,
                    task,
                    tasks,
                    combine,
                },
        } => {
            let step = crate::service::executor::JobStep::from_flags(task, tasks, combine)?;
            crate::service::executor::run_child(&dir, threads, step)
        }
    }
}

/// Prints pretty JSON to stdout. A closed pipe (`ttt inspect … | head`) is not an error.
fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    print_text(&(serde_json::to_string_pretty(value)? + "\n"))
}

/// Writes `text` to stdout; a closed pipe is not an error.
fn print_text(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

/// The units of a snapshot's numbers: simulation metadata that a Gadget header does not record.
/// Each flag overrides the metadata (a `manifest.json` beside the snapshot), which overrides
/// Gadget's defaults (kpc/h, 1e10 M☉/h, km/s, u = v_pec/√a).
#[derive(Debug, Clone, Default, Args)]
pub struct UnitArgs {
    /// Length unit of the file: `kpc/h`, `mpc/h`, or a number of Mpc/h.
    #[arg(long, value_parser = parse_length_unit)]
    pub length_unit: Option<f64>,
    /// Mass unit of the file in M☉/h.
    #[arg(long)]
    pub mass_unit: Option<f64>,
    /// Velocity unit of the file in km/s.
    #[arg(long)]
    pub velocity_unit: Option<f64>,
    /// What the velocity block holds: Gadget's u = v_pec/√a, or the peculiar velocity.
    #[arg(long, value_enum)]
    pub velocity: Option<VelocityArg>,
}

/// The velocity conventions a file can use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum VelocityArg {
    /// u = v_pec/√a (Gadget's cosmological convention).
    Gadget,
    /// The peculiar velocity itself.
    Peculiar,
}

impl UnitArgs {
    /// The units: these flags over `base` (the metadata's units, or Gadget's defaults).
    ///
    /// # Errors
    /// When a unit is not a positive finite number.
    pub fn to_units(&self, base: SnapshotUnits) -> anyhow::Result<SnapshotUnits> {
        let units = SnapshotUnits {
            length_mpc_h: self.length_unit.unwrap_or(base.length_mpc_h),
            mass_msun_h: self.mass_unit.unwrap_or(base.mass_msun_h),
            velocity_kms: self.velocity_unit.unwrap_or(base.velocity_kms),
            velocity: match self.velocity {
                Some(VelocityArg::Gadget) => VelocityConvention::GadgetSqrtA,
                Some(VelocityArg::Peculiar) => VelocityConvention::Peculiar,
                None => base.velocity,
            },
        };
        units.validate()?;
        Ok(units)
    }
}

fn parse_length_unit(s: &str) -> Result<f64, String> {
    match s.to_ascii_lowercase().as_str() {
        "kpc/h" => Ok(1e-3),
        "mpc/h" => Ok(1.0),
        other => match other.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
            _ => Err(format!(
                "length unit must be kpc/h, mpc/h or a positive number of Mpc/h, not {s:?}"
            )),
        },
    }
}
