//! End-to-end tests of the `ttt` binary, one module per area, in one test binary so that the
//! harness (`common`) and the crate are compiled and linked once.

mod common;

mod catalogue_haloes;
mod catalogues;
mod cli;
mod dashboard;
mod figures;
mod finder_sets;
mod hbt_haloes;
mod hdf5;
mod in_place;
mod python_client;
mod readme;
mod remote;
mod service;
mod service_catalogues;
mod service_hdf5;
mod service_jobs;
mod service_load;
mod service_snapshots;
mod slurm;
mod tabular;
mod tls;
