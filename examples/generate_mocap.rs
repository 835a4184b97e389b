//! Writes the repo's own small Acclaim skeleton and motion, `assets/mocap/sample.asf` and
//! `assets/mocap/wave.amc`, from the code in `examples/support/mocap_sample.rs`.
//!
//! Run with `cargo run --example generate_mocap`; `tests/asf.rs` checks that the committed files
//! are exactly what this writes.

#[path = "support/mocap_sample.rs"]
mod mocap_sample;
#[path = "support/repo_dir.rs"]
mod repo_dir;

fn main() -> std::io::Result<()> {
    let dir = repo_dir::repo_dir().join("assets/mocap");
    std::fs::create_dir_all(&dir)?;
    for (name, text) in [("sample.asf", mocap_sample::asf()), ("wave.amc", mocap_sample::amc())] {
        let path = dir.join(name);
        std::fs::write(&path, &text)?;
        println!("wrote {} ({} bytes)", path.display(), text.len());
    }
    Ok(())
}
