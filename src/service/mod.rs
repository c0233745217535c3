//! The HTTP service: for now only the content-addressed store of uploaded snapshot files.

pub mod store;
