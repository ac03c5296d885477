//! Atomic file and folder replacement.

use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file beside it, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".part");
    let tmp = std::path::PathBuf::from(tmp);
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

/// Moves the finished folder `staged` to `target`, replacing an older `target`: the old one is
/// renamed aside first, so at every moment one complete version exists under a known name.
pub fn replace_dir(staged: &Path, target: &Path) -> std::io::Result<()> {
    if target.exists() {
        let old = target.with_extension("old");
        if old.exists() {
            std::fs::remove_dir_all(&old)?;
        }
        std::fs::rename(target, &old)?;
        std::fs::rename(staged, target)?;
        std::fs::remove_dir_all(&old)
    } else {
        std::fs::rename(staged, target)
    }
}
