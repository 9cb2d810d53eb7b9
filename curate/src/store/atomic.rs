//! Atomic file writes (a temporary beside the file, flushed, renamed) and sweeping the
//! temporaries a killed writer left.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{StoreError, store_err};

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, flushed,
/// then renamed. An existing file with identical content is left untouched, so reruns that
/// produce the same bytes rewrite nothing.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<bool, StoreError> {
    if let Ok(existing) = fs::read(path)
        && existing == bytes
    {
        return Ok(false);
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(store_err("creating directory", dir))?;
    let tmp = tmp_path(path);
    let result = (|| {
        let mut f = fs::File::create(&tmp).map_err(store_err("creating", &tmp))?;
        f.write_all(bytes).map_err(store_err("writing", &tmp))?;
        f.sync_data().map_err(store_err("flushing", &tmp))?;
        drop(f);
        fs::rename(&tmp, path).map_err(store_err("renaming into place", path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map(|()| true)
}

fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

fn is_tmp_name(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

/// Removes the temporaries that earlier, killed writers of `path` left beside it
/// (`.<name>.<pid>.tmp`). Only for files one process at a time writes: an item's label files
/// (its shard's lock), the manifest (the manifest lock), a shard's run records.
pub fn remove_leftover_tmp_of(path: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else { return };
    let prefix = format!(".{}.", name.to_string_lossy());
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let n = entry.file_name().to_string_lossy().into_owned();
        if n.starts_with(&prefix) && is_tmp_name(&n) {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// Removes temporaries a killed process left directly in `dir` (not below it).
pub fn remove_leftover_tmp(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if is_tmp_name(&name) && entry.path().is_file() {
            let _ = fs::remove_file(entry.path());
        }
    }
}
