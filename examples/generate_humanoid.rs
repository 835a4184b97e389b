//! Writes the bundled humanoid, `assets/models/humanoid.glb`, from the code in
//! `examples/support/humanoid_glb.rs` (skeleton with IK extras, skinned mesh, material, clips).
//!
//! Run with `cargo run --example generate_humanoid`; `tests/humanoid_asset.rs` checks that the committed
//! file is exactly what this writes.

#[path = "support/humanoid_glb.rs"]
mod humanoid_glb;
#[path = "support/repo_dir.rs"]
mod repo_dir;

fn main() -> std::io::Result<()> {
    let path = repo_dir::repo_dir().join("assets/models/humanoid.glb");
    std::fs::create_dir_all(path.parent().expect("a file path has a parent"))?;
    let bytes = humanoid_glb::glb();
    std::fs::write(&path, &bytes)?;
    println!("wrote {} ({} bytes)", path.display(), bytes.len());
    Ok(())
}
