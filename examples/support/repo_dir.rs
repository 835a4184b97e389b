//! Where the repository's files are, for the examples and tests that read or write them.

use std::path::PathBuf;

/// The crate's root folder: `CARGO_MANIFEST_DIR` as `cargo run` and `cargo test` set it when they
/// start the program, else (the binary started directly) the folder it was built from.
///
/// The value `env!` bakes in at build time is not enough on its own: a target folder shared by
/// two checkouts (as `.ci/run` shares `~/.cache/bevy_jacobian_ik/target`) reuses a binary built
/// in the other checkout, whose baked-in path may no longer exist.
#[must_use]
pub fn repo_dir() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
}
