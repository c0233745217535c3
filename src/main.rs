//! `ttt`: the tidal-torque command line. All the work is in the library; this is glue.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = tidal_torque::cli::Cli::parse();
    match tidal_torque::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
