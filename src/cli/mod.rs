//! The `ttt` command line: one clap definition, one function per subcommand.

mod synth;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

pub use synth::{SynthArgs, write_universe};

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
    /// Build the default demo universe and show what was made.
    Demo {
        /// Where to write it.
        #[arg(long, default_value = "demo-universe")]
        dir: PathBuf,
    },
    /// Print the header and a summary of Gadget snapshots as JSON (an array for several).
    Inspect {
        /// Snapshot files, or the base name of a multi-file snapshot (`snap_005` for
        /// `snap_005.0`, `snap_005.1`, …).
        #[arg(required = true)]
        files: Vec<PathBuf>,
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
        Command::Demo { dir } => synth::run_demo(dir),
        Command::Inspect { files } => {
            let value = crate::inspect::run_inspect(&files)?;
            print_json(&value)
        }
    }
}

/// Prints pretty JSON to stdout. A closed pipe (`ttt inspect … | head`) is not an error.
fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    use std::io::Write;
    let text = serde_json::to_string_pretty(value)?;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}
