//! Writes the seed corpus of every fuzz target to `OUT/TARGET/NAME` (used by `scripts/fuzz.sh`).

use anyhow::Context;

fn main() -> anyhow::Result<()> {
    let out = std::env::args_os().nth(1).context("usage: fuzz_seeds OUT_DIR [REPO_ROOT]")?;
    let root = std::env::args_os()
        .nth(2)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".."));
    let seeds = uw_fuzz::seeds::generate(&root)?;
    for s in &seeds {
        let dir = std::path::Path::new(&out).join(s.target);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(dir.join(&s.name), &s.bytes)?;
    }
    println!("{} seeds in {}", seeds.len(), std::path::Path::new(&out).display());
    Ok(())
}
