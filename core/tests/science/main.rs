//! The science core's tests: closed forms, the real GADGET-4 fixture against an independent
//! implementation, and invariances, one module per area in one test binary.

mod common;

mod ahf;
mod alignment;
mod analysis;
mod correlation;
mod cosmology;
mod fof;
mod gadget;
mod haloes;
mod protohalo;
mod rockstar;
mod spec_schema;
mod spin_correlations;
mod stages;
mod synth;
mod tophat_grid;
mod torque;
mod unbind;
