//! Stand-in for the catalogue readers (replaced by the real module).
#![allow(missing_docs, clippy::missing_errors_doc)]
use std::path::{Path, PathBuf};
use ttt_core::halo::catalogue::GroupCatalogue;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueInfo {
    pub format: String,
    pub num_files: u32,
    pub n_groups: u64,
    pub n_subhaloes: u64,
    pub n_ids: u64,
    pub scale_factor: f64,
    pub redshift: f64,
    pub box_file_units: f64,
    pub bytes: u64,
}

pub fn is_catalogue(_path: &Path) -> anyhow::Result<bool> {
    unimplemented!()
}
pub fn open_catalogue(_path: &Path) -> anyhow::Result<(GroupCatalogue, CatalogueInfo)> {
    unimplemented!()
}
pub fn load_catalogue_files(_paths: &[PathBuf]) -> anyhow::Result<(GroupCatalogue, CatalogueInfo)> {
    unimplemented!()
}
pub fn validate_catalogue_part(_path: &Path) -> anyhow::Result<CatalogueInfo> {
    unimplemented!()
}
