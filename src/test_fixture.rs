//! The GADGET-4 fixture for the unit tests of the shell.

/// The fixture directory, with a trailing slash.
pub const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/gadget4-tcdm-32/"
);

/// The bytes of a fixture file, `name` below [`FIXTURE`].
pub fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(format!("{FIXTURE}{name}")).expect("fixture")
}
