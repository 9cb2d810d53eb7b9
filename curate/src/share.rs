//! Stage results shared between work directories by fingerprint (`runtime.share_dir`):
//! a stage that finishes publishes its artifacts (hard links, no copy) under
//! `<share>/<stage>/<fp[..2]>/<fingerprint>/`, and any work directory that needs the same
//! fingerprint adopts them instead of computing them again. Nothing is special-cased: a
//! result is reused exactly when its fingerprint — parameters, inputs, models, version —
//! is the same (`curate ablate` runs SAM3 once per panorama for every crop grid this way).
//! Stages that write outside their directory (`export`) are never shared.

use std::path::{Path, PathBuf};

use crate::store::{STAGE_RECORD, StageRecord, StageStatus, StoreError, write_atomic};

/// A shared store of finished stage results.
#[derive(Debug, Clone)]
pub struct Share {
    root: PathBuf,
}

fn err<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> StoreError + 'a {
    move |source| StoreError { action, path: path.to_path_buf(), source }
}

/// Hard-links `from` to `to` (replacing `to`), copying when the two are on different
/// filesystems.
fn link(from: &Path, to: &Path) -> Result<(), StoreError> {
    if let Some(dir) = to.parent() {
        std::fs::create_dir_all(dir).map_err(err("creating directory", dir))?;
    }
    let _ = std::fs::remove_file(to);
    match std::fs::hard_link(from, to) {
        Ok(()) => Ok(()),
        Err(_) => std::fs::copy(from, to).map(|_| ()).map_err(err("copying", to)),
    }
}

impl Share {
    /// The store at `root` (created on first publish).
    pub fn new(root: &Path) -> Self {
        Self { root: root.to_path_buf() }
    }

    fn dir(&self, stage: &str, fingerprint: &str) -> PathBuf {
        let prefix = fingerprint.get(..2).unwrap_or("__");
        self.root.join(stage).join(prefix).join(fingerprint)
    }

    /// The shared record for `fingerprint` when it is complete and intact.
    pub fn find(&self, stage: &str, fingerprint: &str) -> Option<(PathBuf, StageRecord)> {
        let dir = self.dir(stage, fingerprint);
        let r = StageRecord::read(&dir).ok().flatten()?;
        let intact = r.status == StageStatus::Done
            && r.fingerprint == fingerprint
            && r.outputs().next().is_none()
            && r.check_files(&dir, &self.root, false).is_none();
        intact.then_some((dir, r))
    }

    /// Puts the shared result for `fingerprint` into `stage_dir` (artifacts linked, the
    /// record last); `None` when the store does not have it.
    pub fn adopt(
        &self,
        stage: &str,
        fingerprint: &str,
        stage_dir: &Path,
    ) -> Result<Option<StageRecord>, StoreError> {
        let Some((dir, record)) = self.find(stage, fingerprint) else { return Ok(None) };
        // An earlier record goes first, so an interrupted adoption is never mistaken for a
        // fresh result.
        let old = stage_dir.join(STAGE_RECORD);
        if old.exists() {
            std::fs::remove_file(&old).map_err(err("removing", &old))?;
        }
        for rel in record.artifacts() {
            link(&dir.join(rel), &stage_dir.join(rel))?;
        }
        let bytes = std::fs::read(dir.join(STAGE_RECORD)).map_err(err("reading", &dir))?;
        write_atomic(&old, &bytes)?;
        Ok(Some(record))
    }

    /// Publishes the finished result in `stage_dir` (a record without outputs); a result
    /// already there is kept.
    pub fn publish(
        &self,
        stage: &str,
        stage_dir: &Path,
        record: &StageRecord,
    ) -> Result<(), StoreError> {
        if record.status != StageStatus::Done || record.outputs().next().is_some() {
            return Ok(());
        }
        let dir = self.dir(stage, &record.fingerprint);
        if dir.join(STAGE_RECORD).is_file() {
            return Ok(());
        }
        let parent = dir.parent().unwrap_or(&self.root).to_path_buf();
        let tmp = parent.join(format!(".{}.{}.tmp", record.fingerprint, std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        for rel in record.artifacts() {
            link(&stage_dir.join(rel), &tmp.join(rel))?;
        }
        std::fs::copy(stage_dir.join(STAGE_RECORD), tmp.join(STAGE_RECORD))
            .map_err(err("copying", &tmp))?;
        // Another process may have published the same result meanwhile: theirs stays.
        if std::fs::rename(&tmp, &dir).is_err() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::StageWriter;

    fn record(fp: &str) -> StageRecord {
        StageRecord::done_for_test("sam3", fp)
    }

    #[test]
    fn a_published_result_is_adopted_by_fingerprint_and_a_damaged_one_is_not() {
        let t = tempfile::tempdir().unwrap();
        let share = Share::new(&t.path().join("share"));
        let a = t.path().join("A/sam3");
        let mut w = StageWriter::begin(&a).unwrap();
        w.write("masks.json", b"[1,2,3]").unwrap();
        w.write("sub/x.bin", b"xx").unwrap();
        w.commit(record("ab12")).unwrap();
        let r = StageRecord::read(&a).unwrap().unwrap();
        share.publish("sam3", &a, &r).unwrap();
        let b = t.path().join("B/sam3");
        assert!(share.adopt("sam3", "other", &b).unwrap().is_none());
        let got = share.adopt("sam3", "ab12", &b).unwrap().unwrap();
        assert_eq!(got.fingerprint, "ab12");
        assert_eq!(std::fs::read(b.join("masks.json")).unwrap(), b"[1,2,3]");
        assert_eq!(std::fs::read(b.join("sub/x.bin")).unwrap(), b"xx");
        assert!(StageRecord::read(&b).unwrap().unwrap().is_fresh("ab12"));
        // Damage in the store: not adopted.
        let stored = t.path().join("share/sam3/ab/ab12/masks.json");
        std::fs::remove_file(&stored).unwrap();
        std::fs::write(&stored, b"[1]").unwrap();
        assert!(share.adopt("sam3", "ab12", &t.path().join("C/sam3")).unwrap().is_none());
    }
}
