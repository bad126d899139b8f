//! Atomic file writes: readers of a path see the old file or the new one, never a partial one,
//! and a crash leaves at most a hidden temporary beside it.

use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Temporaries written by this process so far: with the process id, a unique name per write, so
/// two threads writing the same path never share a temporary.
static TEMPORARIES: AtomicU64 = AtomicU64::new(0);

/// Write `bytes` to `path` atomically: into a temporary file in the same directory (see
/// [`temp_prefix`]), synced to disk, renamed over `path`, then the directory synced so the rename
/// is durable too (best effort: not every platform can sync a directory). Missing parent
/// directories are created. On failure the temporary is removed and an existing `path` is
/// left as it was. The error is the operation's own; callers name `path` in theirs.
pub fn write_atomic(path: &Path, bytes: impl AsRef<[u8]>) -> std::io::Result<()> {
    let dir = parent_dir(path);
    std::fs::create_dir_all(&dir)?;
    let n = TEMPORARIES.fetch_add(1, Ordering::Relaxed);
    let tmp = dir.join(format!("{}{}-{n}", temp_prefix(path), std::process::id()));
    let written = write_synced(&tmp, bytes.as_ref()).and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    File::open(&dir).and_then(|d| d.sync_all()).ok();
    Ok(())
}

/// The name every temporary of `path` starts with: `.{file name}.tmp-` (followed by the process
/// id and a counter), hidden, in `path`'s directory. A writer holding a lock on `path` may
/// remove leftovers of crashed writers by this prefix.
pub fn temp_prefix(path: &Path) -> String {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    format!(".{name}.tmp-")
}

/// The directory `path` is in (`.` for a bare file name).
pub fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    }
}

fn write_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut file = File::create(path)?;
    file.write_all(bytes)?;
    file.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("speci-util-fs-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> =
            std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        names
    }

    /// The target is replaced whole and nothing else is left in its directory.
    #[test]
    fn a_write_replaces_the_target_and_leaves_no_temporary() {
        let dir = scratch("replace");
        let path = dir.join("report.md");
        write_atomic(&path, "first").unwrap();
        write_atomic(&path, b"second, longer").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "second, longer");
        assert_eq!(entries(&dir), vec!["report.md".to_string()]);
        write_atomic(&dir.join("new/sub/file.bin"), [1u8, 2, 3]).unwrap();
        assert_eq!(std::fs::read(dir.join("new/sub/file.bin")).unwrap(), vec![1, 2, 3]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A write that cannot complete (the path is a non-empty directory, so the rename fails)
    /// leaves what was there and no temporary.
    #[test]
    fn a_failed_write_keeps_the_existing_file_and_removes_its_temporary() {
        let dir = scratch("fail");
        let target = dir.join("taken");
        std::fs::create_dir_all(target.join("inside")).unwrap();
        assert!(write_atomic(&target, "text").is_err());
        assert!(target.join("inside").is_dir());
        assert_eq!(entries(&dir), vec!["taken".to_string()]);
        // A file in a directory that cannot be created: the existing sibling is untouched.
        let kept = dir.join("kept.txt");
        write_atomic(&kept, "old").unwrap();
        assert!(write_atomic(&kept.join("child"), "new").is_err());
        assert_eq!(std::fs::read_to_string(&kept).unwrap(), "old");
        assert_eq!(entries(&dir), vec!["kept.txt".to_string(), "taken".to_string()]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn temporaries_are_hidden_siblings_named_after_the_target() {
        assert_eq!(temp_prefix(Path::new("results/table.parquet")), ".table.parquet.tmp-");
        assert_eq!(parent_dir(Path::new("table.parquet")), PathBuf::from("."));
        assert_eq!(parent_dir(Path::new("a/b.md")), PathBuf::from("a"));
    }
}
