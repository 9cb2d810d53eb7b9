//! The verdict questions of one item: its labelled masks' crops rendered and written, each
//! asked unless the item's verdict cache knows the answer, the answers cached.

use std::collections::BTreeMap;

use serde::Serialize;
use vlm::Verdict;

use super::{Answer, CacheEntry, VerifyStage, crop, verify_crop};
use crate::config::AnswerMode;
use crate::imageio::{jpeg_rgb, png_rgb};
use crate::masks::BitMask;
use crate::stages::StageError;
use crate::stages::matching::Matches;
use crate::store::{StageWriter, hash_bytes, hash_json, write_atomic};

/// One labelled mask to verify.
pub(super) struct Job {
    pub(super) index: usize,
    pub(super) label: String,
    pub(super) label_id: u32,
    pub(super) key: String,
    pub(super) crop_rel: String,
}

/// The verifier's answers by mask index, and the first error that stops the run.
pub(super) struct Asked {
    pub(super) answers: BTreeMap<usize, vlm::Outcome>,
    pub(super) fatal: Option<StageError>,
}

impl VerifyStage {
    /// Renders and writes every labelled mask's crop; one job (with the crop's bytes) each.
    pub(super) fn verdict_jobs(
        &self,
        erp: &projection::Rgb8,
        matches: &Matches,
        masks: &[BitMask],
        shared: &BTreeMap<usize, super::SharedMask>,
        out: &mut StageWriter,
    ) -> Result<Vec<(Job, Vec<u8>)>, StageError> {
        let mut jobs = Vec::new();
        for (k, m) in matches.masks.iter().enumerate() {
            let (Some(label_id), Some(label)) = (m.label, m.class.clone()) else { continue };
            if shared.contains_key(&k) {
                continue;
            }
            let img = crop::render(erp, &masks[k], self.p.margin, self.p.max_side);
            let (bytes, ext) = encode_crop(&img, self.png())?;
            let crop = verify_crop(m.mask, ext);
            out.put(&crop, &bytes[..])?;
            let parts = (
                hash_bytes(&bytes),
                &label,
                self.question(&label),
                &self.p.model,
                &self.p.sampling,
            );
            let key = match self.p.answer {
                AnswerMode::Free => hash_json(&parts),
                AnswerMode::Schema => hash_json(&(parts, "schema")),
            }
            .map_err(|e| StageError::fatal_from("hashing a verdict cache key", e))?;
            jobs.push((Job { index: k, label, label_id, key, crop_rel: crop.item_rel() }, bytes));
        }
        Ok(jobs)
    }

    /// Asks every job the cache does not answer; a signal gives up the rest.
    pub(super) fn ask_verdicts(
        &self,
        jobs: &[(Job, Vec<u8>)],
        cache: &BTreeMap<String, CacheEntry>,
    ) -> Asked {
        let verifier = &self.verifier;
        let mut handles = Vec::new();
        for (job, bytes) in jobs {
            if cache.contains_key(&job.key) {
                continue;
            }
            let client = verifier.client.clone();
            let question = self.question(&job.label);
            let (bytes, mime) = (bytes.clone(), self.mime());
            handles.push((
                job.index,
                verifier.runtime.spawn(async move { client.verify(&bytes, mime, &question).await }),
            ));
        }
        let mut asked = Asked { answers: BTreeMap::new(), fatal: None };
        let mut stopped = false;
        for (index, mut h) in handles {
            // A signal gives up the item's remaining requests (an open breaker's wait too):
            // what was answered is cached, the stage is not recorded.
            let joined = loop {
                if stopped || crate::signals::requested() {
                    stopped = true;
                    h.abort();
                    break None;
                }
                let tick = async {
                    tokio::time::timeout(std::time::Duration::from_millis(100), &mut h).await
                };
                if let Ok(r) = verifier.runtime.block_on(tick) {
                    break Some(r);
                }
            };
            let Some(joined) = joined else {
                asked.fatal.get_or_insert(StageError::fatal(
                    "stopped by a signal before its answers were all in (the answers so far are cached)",
                ));
                continue;
            };
            match joined {
                Ok(Ok(o)) => {
                    asked.answers.insert(index, o);
                }
                Ok(Err(e)) => {
                    asked.fatal.get_or_insert(StageError::fatal_from("the verifier stopped", e));
                }
                Err(e) => {
                    asked.fatal.get_or_insert(StageError::fatal_from("a verifier task failed", e));
                }
            }
        }
        asked
    }
}

impl VerifyStage {
    pub(super) fn save_cache(
        &self,
        path: &std::path::Path,
        cache: &mut BTreeMap<String, CacheEntry>,
        jobs: &[(Job, Vec<u8>)],
        asked: &BTreeMap<usize, vlm::Outcome>,
    ) -> Result<(), StageError> {
        let mut changed = false;
        for (job, _) in jobs {
            // Failures are not remembered: the rerun asks again.
            if let Some(o) = asked.get(&job.index)
                && o.verdict != Verdict::Failed
            {
                cache.insert(
                    job.key.clone(),
                    CacheEntry { key: job.key.clone(), answer: Answer::from(o) },
                );
                changed = true;
            }
        }
        if changed {
            write_cache(path, cache, "serialising the verdict cache")?;
        }
        Ok(())
    }
}

/// A per-item answer cache (one JSON object a line) by key; a line that does not read (a
/// file cut by a kill) is left out, so its question is asked again.
pub(super) fn read_cache<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    key: impl Fn(&T) -> &String,
) -> BTreeMap<String, T> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<T>(l).ok())
        .map(|e| (key(&e).clone(), e))
        .collect()
}

/// Writes an answer cache atomically, in key order.
pub(super) fn write_cache<T: Serialize>(
    path: &std::path::Path,
    cache: &BTreeMap<String, T>,
    what: &'static str,
) -> Result<(), StageError> {
    let mut text = String::new();
    for e in cache.values() {
        let line = serde_json::to_string(e).map_err(|e| StageError::fatal_from(what, e))?;
        text.push_str(&line);
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// A crop as the verifier sends it: PNG, or JPEG at quality 92; with its file extension.
pub(super) fn encode_crop(
    img: &projection::Rgb8,
    png: bool,
) -> Result<(Vec<u8>, &'static str), StageError> {
    Ok(if png { (png_rgb("crop", img)?, "png") } else { (jpeg_rgb("crop", img, 92)?, "jpg") })
}
