//! Stage `verify`: every labelled mask is shown to a VLM as a red-outlined crop with the
//! paper's question; masks judged Incorrect are dropped (docs/verify.md), or, with
//! `verify.on_incorrect = "relabel"`, asked which of their candidate classes they are (their
//! own label among them, so the class question is a second check of the verdict).

mod classes;
mod client;
pub mod crop;
mod records;
mod share;
mod verdicts;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use self::classes::{Choices, ClassJob};
pub use self::client::Verifier;
use self::client::sampling;
use self::share::ShareParams;
pub use self::share::{SHARED, SharedFile, SharedMask};
use self::verdicts::{Asked, Job, read_cache};
use super::matching::MATCHES;
use super::sam3::{MASKS, MaskRecord, decode_masks};
use super::{ItemCtx, LoadError, Recorded, StageError, StageId, StageRun, StageSpec, Workers};
use crate::artifacts::IdMap;
use crate::config::{AnswerMode, Config, ImageFormat, OnIncorrect, Unparsed};
use crate::masks::BitMask;
use crate::store::{StageWriter, hash_json};
use vlm::Verdict;

pub use self::records::{
    ClassAnswer, INSTANCES_VERIFIED, LABELLED, LabelledRecord, RECORD, SEMANTIC_VERIFIED, VERDICTS,
    VERIFY_SUMMARY, VerdictRecord, VerifyRecord, VerifySummary, verify_crop,
};

/// The option that leaves a mask without a class.
pub const NONE_OF_THESE: &str = "none of these";

/// A verifier's answer to one question, as the cache keeps it and `verdicts.jsonl` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Answer {
    verdict: Verdict,
    reply: String,
    reasoning: Option<String>,
    finish_reason: Option<String>,
    latency_ms: u64,
    attempts: u32,
    followup: bool,
}

impl From<&vlm::Outcome> for Answer {
    fn from(o: &vlm::Outcome) -> Self {
        Self {
            verdict: o.verdict,
            reply: o.reply.clone(),
            reasoning: o.reasoning.clone(),
            finish_reason: o.finish_reason.clone(),
            latency_ms: o.latency_ms,
            attempts: o.attempts,
            followup: o.followup,
        }
    }
}

/// What the cache keeps per question.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CacheEntry {
    key: String,
    #[serde(flatten)]
    answer: Answer,
}

const CACHE_FILE: &str = "verify-cache.jsonl";

/// Which class question the stage asks: 2 offers an Incorrect mask its own label too.
const CLASS_QUESTION_VERSION: u32 = 2;

/// Verdict counts across the run, for the progress line.
#[derive(Debug, Default)]
pub struct Counters {
    correct: AtomicU64,
    incorrect: AtomicU64,
    unparsed: AtomicU64,
    failed: AtomicU64,
    cached: AtomicU64,
}

impl Counters {
    fn count(&self, verdict: Verdict, cached: bool) {
        match verdict {
            Verdict::Correct => self.correct.fetch_add(1, Ordering::Relaxed),
            Verdict::Incorrect => self.incorrect.fetch_add(1, Ordering::Relaxed),
            Verdict::Unparsed => self.unparsed.fetch_add(1, Ordering::Relaxed),
            Verdict::Failed => self.failed.fetch_add(1, Ordering::Relaxed),
        };
        if cached {
            self.cached.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// What decides a verdict: the question, the model, the sampling, the crops and the policy
/// for unparsed replies (the server's address and the client's limits do not).
#[derive(Debug, Clone, Serialize)]
struct VerifyParams {
    prompt: String,
    model: String,
    sampling: String,
    max_side: u32,
    margin: f64,
    image_format: ImageFormat,
    unparsed: Unparsed,
    /// Left out at the default (`free`), so the paper's setting keeps its fingerprint.
    #[serde(skip_serializing_if = "is_free")]
    answer: AnswerMode,
    #[serde(skip_serializing_if = "is_remove")]
    on_incorrect: OnIncorrect,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    label_unlabelled: bool,
    /// Left out when no class question is asked (the paper's setting keeps its fingerprint).
    #[serde(skip_serializing_if = "Option::is_none")]
    class_question: Option<u32>,
    /// `share_across_views` (left out when off, so the fingerprint stays).
    #[serde(skip_serializing_if = "Option::is_none")]
    share: Option<ShareParams>,
}

fn is_free(a: &AnswerMode) -> bool {
    *a == AnswerMode::Free
}

fn is_remove(o: &OnIncorrect) -> bool {
    *o == OnIncorrect::Remove
}

/// The `verify` stage's spec.
pub fn spec(config: &Config) -> Result<StageSpec, LoadError> {
    let v = &config.verify;
    let prompt = if v.prompt.is_empty() { vlm::PAPER_PROMPT.to_string() } else { v.prompt.clone() };
    let s = sampling(config);
    // Greedy hashes what it always did; a preset adds its top_k and presence penalty.
    let sampling = if s.top_k.is_none() && s.presence_penalty.is_none() {
        hash_json(&(s.temperature, s.top_p, s.max_tokens, s.seed))
    } else {
        hash_json(&(s.temperature, s.top_p, s.max_tokens, s.seed, s.top_k, s.presence_penalty))
    }
    .map_err(|e| LoadError::Config(format!("verify sampling parameters: {e}")))?;
    let params = VerifyParams {
        prompt,
        model: v.model.clone(),
        sampling,
        max_side: v.max_side,
        margin: v.margin,
        image_format: v.image_format,
        unparsed: v.unparsed,
        answer: v.answer,
        on_incorrect: v.on_incorrect,
        label_unlabelled: v.label_unlabelled,
        class_question: (v.on_incorrect == OnIncorrect::Relabel || v.label_unlabelled)
            .then_some(CLASS_QUESTION_VERSION),
        share: v.share_across_views.then_some(ShareParams {
            overlap: v.share_overlap,
            min_seen: config.consensus.min_seen,
            step: config.consensus.sample_step,
            occlusion_abs_m: config.consensus.occlusion_abs_m,
            occlusion_rel: config.consensus.occlusion_rel,
        }),
    };
    let share = params.share.is_some();
    let workers = (v.concurrency as usize / 8).clamp(2, 32);
    let spec = StageSpec::new(StageId::Verify, params, |p, ctx| {
        let verifier = Verifier::connect(ctx.config).map_err(LoadError::Unavailable)?;
        Ok(Box::new(VerifyStage { p: p.clone(), verifier, counters: Arc::default() })
            as Box<dyn StageRun>)
    })?
    .with_source()
    .with_overrides()
    .with_upstream(vec![StageId::Sam3, StageId::Match])
    .with_workers(Workers::Fixed(workers));
    // Sharing reads the earlier panoramas' matched masks: a scene stage then.
    Ok(if share { spec.with_scene(vec![StageId::Match]) } else { spec })
}

/// The `verify` stage, connected to its server.
pub struct VerifyStage {
    p: VerifyParams,
    verifier: Verifier,
    counters: Arc<Counters>,
}

impl VerifyStage {
    /// The question about `label`.
    pub fn question(&self, label: &str) -> String {
        self.p.prompt.replace("{lbl}", label)
    }

    fn png(&self) -> bool {
        self.p.image_format == ImageFormat::Png
    }

    fn mime(&self) -> &'static str {
        if self.png() { "image/png" } else { "image/jpeg" }
    }
}

impl StageRun for VerifyStage {
    fn progress_message(&self) -> Option<String> {
        let c = &self.counters;
        let in_flight = self.verifier.client.in_flight();
        Some(format!(
            "in flight {in_flight}, correct {}, incorrect {}, unparsed {}, failed {}, cached {}",
            c.correct.load(Ordering::Relaxed),
            c.incorrect.load(Ordering::Relaxed),
            c.unparsed.load(Ordering::Relaxed),
            c.failed.load(Ordering::Relaxed),
            c.cached.load(Ordering::Relaxed)
        ))
    }

    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Recorded, StageError> {
        let erp = &item.erp()?.rgb;
        let (w, h) = (erp.width(), erp.height());
        let matches = MATCHES.read(item)?;
        let records = MASKS.read(item)?;
        let masks = decode_masks(&records)?;
        // The item's verdict cache survives reruns of the stage.
        let cache_path = item.dir.join(CACHE_FILE);
        let mut cache = read_cache(&cache_path, |e: &CacheEntry| &e.key);
        // Masks an earlier panorama of the scene shows take its verdict (`consensus` gives it).
        let shared = self.shared_masks(item, &matches, (w, h))?;
        // Render every other labelled mask's crop (CPU), then ask what the cache does not know.
        let jobs = self.verdict_jobs(erp, &matches, &masks, &shared, out)?;
        let asked = self.ask_verdicts(&jobs, &cache);
        // Whatever was answered is kept in the cache, also for the rerun after a fatal error.
        self.save_cache(&cache_path, &mut cache, &jobs, &asked.answers)?;
        if let Some(e) = asked.fatal {
            return Err(e);
        }
        let verdict_of = |job: &Job| match asked.answers.get(&job.index) {
            Some(o) => o.verdict,
            None => cache[&job.key].answer.verdict,
        };
        let class_jobs = self.class_jobs(item, (erp, &matches, &masks), &jobs, verdict_of, out)?;
        let choices = self.ask_classes(item, &matches, &class_jobs)?;
        let mut keep: Vec<Option<u32>> = vec![None; masks.len()];
        let mut counts = VerifyRecord {
            labelled: (jobs.len() + shared.len()) as u64,
            kept: 0,
            removed: 0,
            unparsed: 0,
            failed: 0,
            cached: 0,
            asked: 0,
            prompt_tokens: 0,
            completion_tokens: 0,
            class_questions: class_jobs.len() as u64,
            relabelled: 0,
            reconfirmed: 0,
            class_cached: choices.cached,
            newly_labelled: 0,
            shared: shared.len() as u64,
        };
        let tally = Tally { jobs: &jobs, asked: &asked, cache: &cache, class_jobs: &class_jobs };
        let verdicts = self.verdicts(&tally, &choices, &records, &mut keep, &mut counts);
        counts.kept += counts.shared;
        out.put(&VERDICTS, &verdicts[..])?;
        for (&k, m) in &shared {
            keep[k] = Some(m.label_id);
        }
        if self.p.label_unlabelled {
            let mut labelled = Vec::new();
            for cj in class_jobs.iter().filter(|cj| cj.crop_rel.is_some()) {
                let answer = choices.answer(cj);
                if let Some(id) = answer.label_id {
                    keep[cj.index] = Some(id);
                    counts.newly_labelled += 1;
                }
                let crop = cj.crop_rel.clone().unwrap_or_default();
                labelled.push(LabelledRecord { mask: records[cj.index].id, answer, crop });
            }
            out.put(&LABELLED, &labelled[..])?;
        }
        // A curator's decisions win over the verifier (`curate review`).
        if let Some(ov) = crate::overrides::ItemOverrides::read(&item.dir)
            .map_err(|e| StageError::item_from("reading the item's overrides", e))?
        {
            let ids: Vec<u32> = records.iter().map(|r| r.id).collect();
            let matched: Vec<Option<u32>> = matches.masks.iter().map(|m| m.label).collect();
            ov.apply(&ids, &matched, &mut keep);
        }
        if self.p.share.is_some() {
            let file = SharedFile { labels: keep.clone(), masks: shared.into_values().collect() };
            out.put(&SHARED, &file)?;
        }
        let refs: Vec<&BitMask> = masks.iter().collect();
        let (class_map, inst_map) = super::matching::core::compose(&refs, &keep, w, h);
        let sem = projection::Gray8::from_raw(w, h, class_map)
            .map_err(|e| StageError::item_from("the verified label map", e))?;
        out.put(&SEMANTIC_VERIFIED, &sem)?;
        out.put(&INSTANCES_VERIFIED, &IdMap { width: w, height: h, ids: &inst_map })?;
        let summary = VerifySummary {
            failed: counts.failed,
            kept: counts.kept,
            removed: counts.removed,
            unparsed: counts.unparsed,
            relabelled: counts.relabelled,
            reconfirmed: counts.reconfirmed,
            newly_labelled: counts.newly_labelled,
            shared: counts.shared,
        };
        out.put(&VERIFY_SUMMARY, &summary)?;
        let (failed, labelled) = (counts.failed, counts.labelled);
        let stats = RECORD.record(&counts)?;
        if failed > 0 {
            return Err(StageError::Incomplete {
                message: format!(
                    "{failed} of {labelled} verifier requests failed (see verify/verdicts.jsonl); rerun to retry only those"
                ),
                stats,
            });
        }
        Ok(stats)
    }
}

/// What the verdict records are made of.
struct Tally<'a> {
    jobs: &'a [(Job, Vec<u8>)],
    asked: &'a Asked,
    cache: &'a BTreeMap<String, CacheEntry>,
    class_jobs: &'a [ClassJob],
}

impl VerifyStage {
    /// One record per verdict question, counting them into `counts` and setting each kept
    /// mask's class in `keep`.
    fn verdicts(
        &self,
        t: &Tally<'_>,
        choices: &Choices,
        records: &[MaskRecord],
        keep: &mut [Option<u32>],
        counts: &mut VerifyRecord,
    ) -> Vec<VerdictRecord> {
        counts.failed += choices.by_mask.values().filter(|(c, _)| c.error.is_some()).count() as u64;
        for o in t.asked.answers.values() {
            counts.prompt_tokens += o.usage.prompt_tokens;
            counts.completion_tokens += o.usage.completion_tokens;
        }
        let mut out = Vec::with_capacity(t.jobs.len());
        for (job, _) in t.jobs {
            let (answer, error, cached, usage, server) = match t.asked.answers.get(&job.index) {
                Some(o) => (Answer::from(o), o.error.clone(), false, Some(o.usage), Some(o.server)),
                None => (t.cache[&job.key].answer.clone(), None, true, None, None),
            };
            let relabelled = t
                .class_jobs
                .iter()
                .find(|cj| cj.index == job.index && cj.crop_rel.is_none())
                .map(|cj| choices.answer(cj));
            let new_label = relabelled.as_ref().and_then(|r| r.label_id);
            let drop = match answer.verdict {
                Verdict::Incorrect => new_label.is_none(),
                Verdict::Unparsed => self.p.unparsed == Unparsed::Remove,
                Verdict::Correct | Verdict::Failed => false,
            };
            self.counters.count(answer.verdict, cached);
            if cached {
                counts.cached += 1;
            } else {
                counts.asked += 1;
            }
            counts.unparsed += u64::from(answer.verdict == Verdict::Unparsed);
            counts.failed += u64::from(answer.verdict == Verdict::Failed);
            if drop {
                counts.removed += 1;
            } else {
                counts.kept += 1;
                match new_label {
                    Some(id) if id == job.label_id => counts.reconfirmed += 1,
                    Some(_) => counts.relabelled += 1,
                    None => {}
                }
                keep[job.index] = Some(new_label.unwrap_or(job.label_id));
            }
            out.push(VerdictRecord {
                mask: records[job.index].id,
                label: job.label.clone(),
                label_id: job.label_id,
                verdict: answer.verdict,
                removed: drop,
                reply: answer.reply,
                reasoning: answer.reasoning,
                finish_reason: answer.finish_reason,
                model: self.p.model.clone(),
                latency_ms: answer.latency_ms,
                attempts: answer.attempts,
                followup: answer.followup,
                cached,
                crop: job.crop_rel.clone(),
                error,
                usage,
                server,
                relabel: relabelled,
            });
        }
        out
    }
}
