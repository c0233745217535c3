//! # tidal-torque
//!
//! The service and command-line shell around the pure science core [`ttt_core`]: everything
//! that touches files, the terminal or the network lives here, and nothing here computes
//! physics.
//!
//! # Layout
//! - [`cli`]: the `ttt` subcommands (`synth`, `demo`, `inspect`, …, `serve`, `token`, and
//!   `remote`, the service's command-line client).
//! - [`service`]: the HTTP batch-analysis service (`ttt serve`) and its SQLite store.
//! - [`filekind`]: what a file is (snapshot or catalogue, binary or HDF5), by content.
//! - [`snapfiles`]: opening snapshot files and multi-file sets from paths, Gadget binary or HDF5.
//! - [`catalogues`]: opening GADGET-4 FoF/SUBFIND catalogues (binary or HDF5, multi-file) from paths.
//! - [`hdf5`]: the HDF5 snapshot reader (GADGET-4, SWIFT, AREPO/TNG layouts) and catalogue reader.
//! - [`inputs`]: an analysis's inputs loaded from files, for `ttt analyze` and the service's jobs.
//! - [`inspect`]: the JSON summary of snapshot files printed by `ttt inspect`.
//! - [`figures`]: the paper's figures drawn as SVG from result documents.
//! - [`tables`]: Tables 1 and 2 laid out as the paper does, for the CLI and the dashboard.
//! - [`tabular`]: tables and per-halo records as flat columns (CSV, HDF5), for the routes and
//!   `ttt analyze`.

pub mod catalogues;
pub mod cli;
pub mod figures;
pub mod filekind;
pub mod hdf5;
pub mod inputs;
pub mod inspect;
pub mod service;
pub mod snapfiles;
pub mod tables;
pub mod tabular;
#[cfg(test)]
mod test_fixture;
