//! Atomic file and folder replacement.

use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file beside it, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// `PATH.part`: where a file is written before it is renamed to `PATH`.
pub fn part_path(path: &Path) -> std::path::PathBuf {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".part");
    std::path::PathBuf::from(tmp)
}

/// Makes the rename of an entry of `path`'s folder durable (fsync of the folder; best effort).
pub fn sync_parent(path: &Path) {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = std::fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
}

/// Writes `path` atomically from what `fill` writes (buffered): `PATH.part`, fsync, rename,
/// fsync of the folder. A kill at any moment leaves the previous file or the new one, whole.
/// When `fill` fails the partial file is removed and `path` is untouched.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn std::io::Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = part_path(path);
    let result = (|| {
        let mut f = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&tmp)?);
        fill(&mut f)?;
        f.flush()?;
        f.get_ref().sync_all()
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path)?;
    sync_parent(path);
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_and_leaves_no_part_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.bin");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert!(!dir.path().join("a.bin.part").exists());
        let err = write_atomic_with(&p, |w| {
            std::io::Write::write_all(w, b"half")?;
            Err(std::io::Error::other("disk full"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert!(!dir.path().join("a.bin.part").exists());
    }

    #[test]
    fn replace_dir_swaps_whole_folders() {
        let dir = tempfile::tempdir().unwrap();
        let (staged, target) = (dir.path().join("new"), dir.path().join("model"));
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("old.txt"), b"x").unwrap();
        std::fs::create_dir(&staged).unwrap();
        std::fs::write(staged.join("new.txt"), b"y").unwrap();
        replace_dir(&staged, &target).unwrap();
        assert!(target.join("new.txt").exists() && !target.join("old.txt").exists());
        assert!(!staged.exists() && !dir.path().join("model.old").exists());
    }
}
