//! The class questions of one item: masks judged Incorrect (`on_incorrect = "relabel"`) and
//! unlabelled masks with candidates (`label_unlabelled`) asked which class they are, with
//! their own answer cache.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use vlm::Verdict;

use super::verdicts::{Job, encode_crop, read_cache, write_cache};
use super::{ClassAnswer, NONE_OF_THESE, OnIncorrect, VerifyStage, crop, verify_crop};
use crate::masks::BitMask;
use crate::stages::matching::{MaskInfo, Matches, SEMANTIC_RAW};
use crate::stages::{ItemCtx, StageError};
use crate::store::{StageWriter, hash_bytes, hash_json};

/// The item's cache of class answers (`on_incorrect = "relabel"`, `label_unlabelled`).
const CLASS_CACHE_FILE: &str = "verify-class-cache.jsonl";

/// What the class-answer cache keeps per question.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ClassCacheEntry {
    key: String,
    chosen: Option<String>,
    reply: String,
}

/// One class question to ask.
pub(super) struct ClassJob {
    pub(super) index: usize,
    pub(super) options: Vec<String>,
    pub(super) bytes: Vec<u8>,
    /// The crop written for an unlabelled mask (`None`: a relabel of a verified mask).
    pub(super) crop_rel: Option<String>,
}

/// The class answers by mask index (the choice and the class id it names), and how many
/// came from the cache.
pub(super) struct Choices {
    pub(super) by_mask: BTreeMap<usize, (vlm::Choice, Option<u32>)>,
    pub(super) cached: u64,
}

impl Choices {
    /// The answer to `cj` as the records show it.
    pub(super) fn answer(&self, cj: &ClassJob) -> ClassAnswer {
        let (c, id) = &self.by_mask[&cj.index];
        ClassAnswer {
            candidates: cj.options.clone(),
            chosen: c.chosen.clone(),
            label_id: *id,
            reply: c.reply.clone(),
            error: c.error.clone(),
        }
    }
}

impl VerifyStage {
    /// The class questions to ask: Incorrect masks with candidates (relabel) and unlabelled
    /// masks with candidates, whose crops are rendered and written here.
    pub(super) fn class_jobs(
        &self,
        item: &ItemCtx<'_>,
        (erp, matches, masks): (&projection::Rgb8, &Matches, &[BitMask]),
        jobs: &[(Job, Vec<u8>)],
        verdict_of: impl Fn(&Job) -> Verdict,
        out: &mut StageWriter,
    ) -> Result<Vec<ClassJob>, StageError> {
        let relabel = self.p.on_incorrect == OnIncorrect::Relabel;
        let mut class_jobs: Vec<ClassJob> = Vec::new();
        if !relabel && !self.p.label_unlabelled {
            return Ok(class_jobs);
        }
        let raw = SEMANTIC_RAW.read(item, erp.width(), erp.height())?;
        let names = class_names(matches);
        if relabel {
            for (job, bytes) in jobs {
                if verdict_of(job) != Verdict::Incorrect {
                    continue;
                }
                let m = &matches.masks[job.index];
                let options = candidates(m, &masks[job.index], &raw, &names, true);
                if options.len() > 1 {
                    class_jobs.push(ClassJob {
                        index: job.index,
                        options,
                        bytes: bytes.clone(),
                        crop_rel: None,
                    });
                }
            }
        }
        if self.p.label_unlabelled {
            for (k, m) in matches.masks.iter().enumerate() {
                if m.label.is_some() {
                    continue;
                }
                let options = candidates(m, &masks[k], &raw, &names, false);
                if options.len() < 2 {
                    continue;
                }
                let img = crop::render(erp, &masks[k], self.p.margin, self.p.max_side);
                let (bytes, ext) = encode_crop(&img, self.png())?;
                let crop = verify_crop(m.mask, ext);
                out.put(&crop, &bytes[..])?;
                class_jobs.push(ClassJob {
                    index: k,
                    options,
                    bytes,
                    crop_rel: Some(crop.item_rel()),
                });
            }
        }
        Ok(class_jobs)
    }

    /// Asks the class questions the item's class cache does not answer; what was answered
    /// is cached (also before a fatal error stops the run), failures are not.
    pub(super) fn ask_classes(
        &self,
        item: &ItemCtx<'_>,
        matches: &Matches,
        class_jobs: &[ClassJob],
    ) -> Result<Choices, StageError> {
        let verifier = &self.verifier;
        // Class answers survive reruns like verdicts do (their own cache file).
        let class_cache_path = item.dir.join(CLASS_CACHE_FILE);
        let mut class_cache = read_cache(&class_cache_path, |e: &ClassCacheEntry| &e.key);
        let ids = class_names(matches);
        let id_of = |c: &vlm::Choice| {
            c.chosen
                .as_deref()
                .filter(|n| *n != NONE_OF_THESE)
                .and_then(|n| ids.iter().find(|(_, name)| name.as_str() == n))
                .map(|(id, _)| *id)
        };
        let mut choices = Choices { by_mask: BTreeMap::new(), cached: 0 };
        let mut class_keys: BTreeMap<usize, String> = BTreeMap::new();
        let mut handles = Vec::new();
        for cj in class_jobs {
            let question = vlm::class_question(&cj.options);
            let key = hash_json(&(
                "class",
                hash_bytes(&cj.bytes),
                &question,
                &self.p.model,
                &self.p.sampling,
            ))
            .map_err(|e| StageError::fatal_from("hashing a class cache key", e))?;
            if let Some(e) = class_cache.get(&key) {
                let c = vlm::Choice {
                    chosen: e.chosen.clone(),
                    reply: e.reply.clone(),
                    error: None,
                    attempts: 0,
                    latency_ms: 0,
                };
                let id = id_of(&c);
                choices.by_mask.insert(cj.index, (c, id));
                choices.cached += 1;
                continue;
            }
            class_keys.insert(cj.index, key);
            let client = verifier.client.clone();
            let (bytes, options, mime) = (cj.bytes.clone(), cj.options.clone(), self.mime());
            handles.push((
                cj.index,
                verifier
                    .runtime
                    .spawn(async move { client.choose(&bytes, mime, &question, &options).await }),
            ));
        }
        let mut class_fatal = None;
        for (index, h) in handles {
            match verifier.runtime.block_on(h) {
                Ok(Ok(c)) => {
                    let id = id_of(&c);
                    choices.by_mask.insert(index, (c, id));
                }
                Ok(Err(e)) => {
                    class_fatal.get_or_insert(StageError::fatal_from("the verifier stopped", e));
                }
                Err(e) => {
                    class_fatal.get_or_insert(StageError::fatal_from("a verifier task failed", e));
                }
            }
        }
        let mut class_changed = false;
        for (index, key) in &class_keys {
            if let Some((c, _)) = choices.by_mask.get(index)
                && c.error.is_none()
            {
                class_cache.insert(
                    key.clone(),
                    ClassCacheEntry {
                        key: key.clone(),
                        chosen: c.chosen.clone(),
                        reply: c.reply.clone(),
                    },
                );
                class_changed = true;
            }
        }
        if class_changed {
            write_cache(&class_cache_path, &class_cache, "serialising the class cache")?;
        }
        match class_fatal {
            Some(e) => Err(e),
            None => Ok(choices),
        }
    }
}

/// Class id → name, from the regions and second-best matches of `matches.json`.
fn class_names(m: &Matches) -> BTreeMap<u32, String> {
    let mut names: BTreeMap<u32, String> =
        m.regions.iter().map(|r| (r.class_id, r.class.clone())).collect();
    for s in m.masks.iter().filter_map(|k| k.second.as_ref()) {
        names.entry(s.class_id).or_insert_with(|| s.class.clone());
    }
    names
}

/// Share of a mask's pixels a crop class must cover inside it to be a candidate.
const CANDIDATE_SHARE: f64 = 0.05;

/// Most classes offered besides "none of these".
const MAX_CANDIDATES: usize = 5;

/// The classes a mask could be: its own label first when `with_own` (an Incorrect verdict's
/// class question, so a right label the judge erred on can stay), then its second-best
/// match, then the classes the crops gave inside it (the raw map, each covering at least
/// [`CANDIDATE_SHARE`] of it, largest first), then "none of these". Only "none of these"
/// when there is no other.
fn candidates(
    m: &MaskInfo,
    mask: &BitMask,
    raw: &projection::Gray8,
    names: &BTreeMap<u32, String>,
    with_own: bool,
) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let push = |name: &str, out: &mut Vec<String>| {
        let own = Some(name) == m.class.as_deref();
        if (with_own || !own) && !out.iter().any(|o| o == name) {
            out.push(name.to_string());
        }
    };
    if with_own && let Some(own) = &m.class {
        push(own, &mut out);
    }
    if let Some(s) = &m.second {
        push(&s.class, &mut out);
    }
    let w = raw.width() as usize;
    let mut hist: BTreeMap<u8, u64> = BTreeMap::new();
    let mut area = 0u64;
    for (x, y) in mask.pixels() {
        area += 1;
        let c = raw.as_raw()[y as usize * w + x as usize];
        if c != 255 {
            *hist.entry(c).or_default() += 1;
        }
    }
    let mut by_size: Vec<(u8, u64)> = hist.into_iter().collect();
    by_size.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    for (c, n) in by_size {
        if (n as f64) < CANDIDATE_SHARE * area as f64 {
            break;
        }
        if let Some(name) = names.get(&u32::from(c)) {
            push(name, &mut out);
        }
    }
    out.truncate(MAX_CANDIDATES);
    out.push(NONE_OF_THESE.to_string());
    out
}
