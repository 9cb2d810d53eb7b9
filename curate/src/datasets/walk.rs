//! Listing an input folder: every file, sorted, links followed once, work directories,
//! packs and hidden folders passed over and named.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::{DatasetError, PACK_MARKER, Skipped, is_work_dir};

/// Lists every file under `input`, relative, `/`-separated, sorted. Symbolic links to
/// folders are followed once (a folder reached twice, a loop, is skipped and named);
/// curate work directories, broken links and unreadable folders are skipped and named.
pub(super) fn walk(input: &Path, skipped: &mut Vec<Skipped>) -> Result<Vec<String>, DatasetError> {
    let meta = std::fs::metadata(input)
        .map_err(|source| DatasetError::Unreadable { path: input.to_path_buf(), source })?;
    if !meta.is_dir() {
        return Err(DatasetError::NotADirectory {
            path: input.to_path_buf(),
            detail: "not a directory".into(),
        });
    }
    let mut out = Vec::new();
    // Every folder listed, by its canonical path: a folder reached twice (through a link,
    // or a link loop) is listed once, the first time in name order.
    let mut seen: BTreeSet<PathBuf> = BTreeSet::new();
    let mut stack = vec![(PathBuf::new(), None::<PathBuf>)];
    while let Some((rel, via_link)) = stack.pop() {
        let dir = input.join(&rel);
        if let Ok(canonical) = std::fs::canonicalize(&dir)
            && !seen.insert(canonical.clone())
        {
            let what = if via_link.is_some() { "symbolic link to" } else { "folder" };
            skipped.push(Skipped {
                path: dir,
                reason: format!(
                    "{what} {}, a folder already listed (a loop or a duplicate)",
                    canonical.display()
                ),
            });
            continue;
        }
        if is_work_dir(&dir) {
            skipped.push(Skipped {
                path: dir,
                reason: "a curate work directory (an --out folder): never read as input".into(),
            });
            continue;
        }
        if dir.join(PACK_MARKER).is_file() {
            skipped.push(Skipped {
                path: dir,
                reason: "a curate pack (`curate pack --to`): never read as input".into(),
            });
            continue;
        }
        let mut entries: Vec<std::fs::DirEntry> = match std::fs::read_dir(&dir) {
            Ok(e) => e.flatten().collect(),
            Err(e) => {
                skipped.push(Skipped { path: dir, reason: format!("folder not readable: {e}") });
                continue;
            }
        };
        entries.sort_by_key(|e| e.file_name());
        let mut subdirs = Vec::new();
        for entry in entries {
            let name = entry.file_name().to_string_lossy().into_owned();
            let child = rel.join(&name);
            let Ok(t) = entry.file_type() else { continue };
            if name.starts_with('.') {
                if t.is_dir() {
                    skipped.push(Skipped {
                        path: entry.path(),
                        reason: "hidden folder (its name starts with `.`): not searched".into(),
                    });
                }
                continue;
            }
            if t.is_dir() {
                subdirs.push((child, None));
            } else if t.is_file() {
                out.push(child.to_string_lossy().replace('\\', "/"));
            } else if t.is_symlink() {
                let path = entry.path();
                match std::fs::metadata(&path) {
                    Ok(m) if m.is_dir() => subdirs.push((child, Some(path))),
                    Ok(_) => out.push(child.to_string_lossy().replace('\\', "/")),
                    Err(_) => skipped.push(Skipped { path, reason: "broken symbolic link".into() }),
                }
            }
        }
        // Popped in name order.
        stack.extend(subdirs.into_iter().rev());
    }
    out.sort();
    Ok(out)
}
