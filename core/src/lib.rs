//! # ttt-core
//!
//! The pure science core of tidal-torque: everything needed to test linear tidal-torque theory
//! (Porciani, Dekel & Hoffman 2002, MNRAS 332, 325) on an N-body simulation, with no I/O beyond
//! `Read`/`Write` streams handed in by the caller, no async, no clock and no environment.
//!
//! # Layout
//! - [`units`]: the internal unit system (Mpc/h, km/s, M☉/h) and physical constants.
//! - [`numerics`]: quadrature, root finding and ODE integration used by the cosmology.
//! - [`cosmology`]: Friedmann models, linear growth, spherical collapse.
//! - [`spectrum`]: CDM power spectra (BBKS, Efstathiou–Bond–White), σ(R), ξ_M(r), J_n(r).
//! - [`field`]: periodic 3-D grids and their FFTs.
//! - [`snapshot`]: Gadget binary snapshots (format 1 and 2), readers and writers over streams,
//!   and the conversion to internal units.
//! - [`synth`]: the embedded demo universe: Gaussian random field, Zel'dovich initial
//!   conditions and a particle-mesh N-body code.
//! - [`periodic`]: minimum images and unwrapping in a periodic box.
//! - [`halo`]: friends-of-friends groups, iterative unbinding and the halo catalogue (§3).
//! - [`progress`]: progress reports and cancellation for long computations.
//! - [`torque`]: Lagrangian tensors, the deformation-tensor fit and the tidal-torque spin.
//! - [`stats`]: percentiles, table-row summaries, angles.
//! - [`correlation`]: spin–spin correlations η(r), η₂(r) over halo pairs, with jackknife
//!   or bootstrap errors.
//! - [`alignment`]: the analytic alignment models of §8 (Lee–Pen ansatz, η₂(r) of eqs. 18 and
//!   19 from an analytic or a measured spectrum, fitted and direct amplitudes a).
//! - [`analysis`]: the whole job: spec, pipeline, Tables 1 and 2, histograms, evolution,
//!   subsamples, and the result document.
#![warn(missing_docs)]

pub mod alignment;
pub mod analysis;
pub mod correlation;
pub mod cosmology;
pub mod field;
pub mod halo;
pub mod numerics;
pub mod periodic;
pub mod progress;
pub mod snapshot;
pub mod spectrum;
pub mod stats;
pub mod synth;
pub mod torque;
pub mod units;
