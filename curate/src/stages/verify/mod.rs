//! Stage `verify`: every labelled mask is shown to a VLM as a red-outlined crop with the
//! paper's question; masks judged Incorrect are dropped (docs/verify.md), or, with
//! `verify.on_incorrect = "relabel"`, asked which of their candidate classes they are (their
//! own label among them, so the class question is a second check of the verdict).

pub mod crop;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use super::sam3::decode_masks;
use super::{
    ItemCtx, LoadError, StageError, StageId, StageRun, StageSpec, Stats, Workers, to_json,
};
use crate::artifacts;
use crate::config::{
    AnswerMode, Config, ImageFormat, OnIncorrect, SamplingPreset, Server, Unparsed,
};
use crate::imageio::{jpeg_rgb, png_gray, png_gray16, png_rgb};
use crate::masks::BitMask;
pub use crate::records::{ClassAnswer, LabelledRecord, VerdictRecord, VerifySummary};
use crate::store::{StageWriter, hash_bytes, hash_json, write_atomic};
use vlm::{Client, ClientConfig, Preset, Sampling, ServerKind, Verdict};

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

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// What `verify` records per item.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerifyRecord {
    /// Labelled masks.
    pub labelled: u64,
    /// Kept.
    pub kept: u64,
    /// Removed.
    pub removed: u64,
    /// Unparsed.
    pub unparsed: u64,
    /// Failed requests.
    pub failed: u64,
    /// Answers taken from the cache.
    pub cached: u64,
    /// Questions sent.
    pub asked: u64,
    /// Prompt tokens the server reported for the questions sent.
    pub prompt_tokens: u64,
    /// Completion tokens (reasoning included) the server reported.
    pub completion_tokens: u64,
    /// Class questions asked (relabel, unlabelled masks).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub class_questions: u64,
    /// Masks judged Incorrect that took another class.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub relabelled: u64,
    /// Masks judged Incorrect whose class question chose their own label.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub reconfirmed: u64,
    /// Class answers taken from the cache.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub class_cached: u64,
    /// Unlabelled masks that took a class.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub newly_labelled: u64,
}

const CACHE_FILE: &str = "verify-cache.jsonl";

/// The item's cache of class answers (`on_incorrect = "relabel"`, `label_unlabelled`).
const CLASS_CACHE_FILE: &str = "verify-class-cache.jsonl";

/// What the class-answer cache keeps per question.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ClassCacheEntry {
    key: String,
    chosen: Option<String>,
    reply: String,
}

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

/// The verifier client and the runtime it runs on.
pub struct Verifier {
    client: Arc<Client>,
    runtime: tokio::runtime::Runtime,
}

impl Verifier {
    /// Builds the client from the config and checks the server (health and model) before
    /// any work.
    pub fn connect(config: &Config) -> Result<Self, String> {
        let v = &config.verify;
        let api_key = std::env::var(&v.api_key_env).ok().filter(|k| !k.is_empty());
        let cfg = ClientConfig {
            base_urls: v.base_url.0.clone(),
            model: v.model.clone(),
            api_key,
            concurrency: v.concurrency as usize,
            timeout: std::time::Duration::from_secs_f64(v.timeout_s),
            connect_timeout: std::time::Duration::from_secs_f64(v.connect_timeout_s),
            retries: v.retries,
            backoff_base: std::time::Duration::from_secs_f64(v.backoff_base_s),
            backoff_max: std::time::Duration::from_secs_f64(v.backoff_max_s),
            breaker_threshold: v.breaker_threshold,
            breaker_wait: std::time::Duration::from_secs_f64(v.breaker_wait_s),
            endpoint_cooldown: std::time::Duration::from_secs_f64(v.endpoint_cooldown_s),
            sampling: sampling(config),
            server: match v.server {
                Server::Auto => None,
                Server::Vllm => Some(ServerKind::Vllm),
                Server::Sglang => Some(ServerKind::Sglang),
                Server::Llamacpp => Some(ServerKind::Llamacpp),
                Server::Ollama => Some(ServerKind::Ollama),
                Server::Openai => Some(ServerKind::Openai),
            },
            ready_timeout: std::time::Duration::from_secs_f64(v.ready_timeout_s),
            max_reply_bytes: usize::try_from(v.max_reply_bytes).unwrap_or(usize::MAX),
            min_prompt_tokens: min_prompt_tokens(config),
            schema_answer: v.answer == AnswerMode::Schema,
            ..ClientConfig::new(v.base_url.0.clone(), v.model.clone())
        };
        let client = Client::new(cfg).map_err(|e| e.to_string())?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("curate-vlm")
            .enable_all()
            .build()
            .map_err(|e| format!("starting the verifier runtime: {e}"))?;
        let health = runtime
            .block_on(client.wait_ready(|m| eprintln!("verify: {m}")))
            .map_err(|e| format!("verify: {e}"))?;
        for e in &health.endpoints {
            eprintln!(
                "verify: {} is {}{}",
                e.url,
                e.server,
                e.serves.as_ref().map(|s| format!(", serving `{s}`")).unwrap_or_default()
            );
        }
        Ok(Self { client: Arc::new(client), runtime })
    }
}

/// A lower bound on a question's prompt tokens, for the check of the server's listed
/// context before any work: the question at six bytes a token (English runs at about four)
/// and the chat template's few tokens. The image is left out (a small crop can be a handful
/// of tokens), so only a context that certainly cannot hold a question is refused here; one
/// that is merely tight is found by the first request, which stops the run.
fn min_prompt_tokens(config: &Config) -> u32 {
    let v = &config.verify;
    let prompt = if v.prompt.is_empty() { vlm::PAPER_PROMPT } else { v.prompt.as_str() };
    u32::try_from(prompt.len() / 6).unwrap_or(u32::MAX).saturating_add(8)
}

fn sampling(config: &Config) -> Sampling {
    let v = &config.verify;
    let preset = match v.sampling {
        SamplingPreset::Greedy => Preset::Greedy,
        SamplingPreset::Qwen3VlInstruct => Preset::Qwen3VlInstruct,
        SamplingPreset::Qwen3VlThinking => Preset::Qwen3VlThinking,
    };
    preset.sampling(v.temperature, v.top_p, v.max_tokens, v.seed)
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
    };
    let workers = (v.concurrency as usize / 8).clamp(2, 32);
    Ok(StageSpec::new(StageId::Verify, params, |p, ctx| {
        let verifier = Verifier::connect(ctx.config).map_err(LoadError::Unavailable)?;
        Ok(Box::new(VerifyStage { p: p.clone(), verifier, counters: Arc::default() })
            as Box<dyn StageRun>)
    })?
    .with_source()
    .with_overrides()
    .with_upstream(vec![StageId::Sam3, StageId::Match])
    .with_workers(Workers::Fixed(workers)))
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

    fn run(&self, item: &ItemCtx<'_>, out: &mut StageWriter) -> Result<Stats, StageError> {
        let verifier = &self.verifier;
        let erp = &item.erp()?.rgb;
        let (w, h) = (erp.width(), erp.height());
        let matches = artifacts::MATCHES.read(item)?;
        let records = artifacts::MASKS.read(item)?;
        let masks = decode_masks(&records)?;
        // The item's verdict cache survives reruns of the stage.
        let cache_path = item.dir.join(CACHE_FILE);
        let mut cache = read_cache(&cache_path, |e: &CacheEntry| &e.key);
        let png = self.p.image_format == ImageFormat::Png;
        // Render every labelled mask's crop (CPU), then ask what the cache does not know.
        let mut jobs = Vec::new();
        for (k, m) in matches.masks.iter().enumerate() {
            let (Some(label_id), Some(label)) = (m.label, m.class.clone()) else { continue };
            let img = crop::render(erp, &masks[k], self.p.margin, self.p.max_side);
            let (bytes, ext) = encode_crop(&img, png)?;
            let crop = artifacts::verify_crop(m.mask, ext);
            out.write(crop.rel(), &bytes)?;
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
        let mime = if png { "image/png" } else { "image/jpeg" };
        let mut handles = Vec::new();
        for (job, bytes) in &jobs {
            if cache.contains_key(&job.key) {
                continue;
            }
            let client = verifier.client.clone();
            let question = self.question(&job.label);
            let bytes = bytes.clone();
            let index = job.index;
            handles.push((
                index,
                verifier.runtime.spawn(async move { client.verify(&bytes, mime, &question).await }),
            ));
        }
        let mut asked: BTreeMap<usize, vlm::Outcome> = BTreeMap::new();
        let mut fatal = None;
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
                fatal.get_or_insert(StageError::fatal(
                    "stopped by a signal before its answers were all in (the answers so far are cached)",
                ));
                continue;
            };
            match joined {
                Ok(Ok(o)) => {
                    asked.insert(index, o);
                }
                Ok(Err(e)) => {
                    fatal.get_or_insert(StageError::fatal_from("the verifier stopped", e));
                }
                Err(e) => {
                    fatal.get_or_insert(StageError::fatal_from("a verifier task failed", e));
                }
            }
        }
        // Whatever was answered is kept in the cache, also for the rerun after a fatal error.
        self.save_cache(&cache_path, &mut cache, &jobs, &asked)?;
        if let Some(e) = fatal {
            return Err(e);
        }
        let verdict_of = |job: &Job| match asked.get(&job.index) {
            Some(o) => o.verdict,
            None => cache[&job.key].answer.verdict,
        };
        // The class questions: masks judged Incorrect (relabel) and unlabelled masks with
        // candidates (label_unlabelled).
        let relabel = self.p.on_incorrect == OnIncorrect::Relabel;
        let mut class_jobs: Vec<ClassJob> = Vec::new();
        if relabel || self.p.label_unlabelled {
            let raw = artifacts::SEMANTIC_RAW.read(item, w, h)?;
            let names = class_names(&matches);
            if relabel {
                for (job, bytes) in &jobs {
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
                    let (bytes, ext) = encode_crop(&img, png)?;
                    let crop = artifacts::verify_crop(m.mask, ext);
                    out.write(crop.rel(), &bytes)?;
                    class_jobs.push(ClassJob {
                        index: k,
                        options,
                        bytes,
                        crop_rel: Some(crop.item_rel()),
                    });
                }
            }
        }
        // Class answers survive reruns like verdicts do (their own cache file).
        let class_cache_path = item.dir.join(CLASS_CACHE_FILE);
        let mut class_cache = read_cache(&class_cache_path, |e: &ClassCacheEntry| &e.key);
        let ids = class_names(&matches);
        let id_of = |c: &vlm::Choice| {
            c.chosen
                .as_deref()
                .filter(|n| *n != NONE_OF_THESE)
                .and_then(|n| ids.iter().find(|(_, name)| name.as_str() == n))
                .map(|(id, _)| *id)
        };
        let mut choices: BTreeMap<usize, (vlm::Choice, Option<u32>)> = BTreeMap::new();
        let mut class_keys: BTreeMap<usize, String> = BTreeMap::new();
        let mut class_cached = 0u64;
        let mut handles = Vec::new();
        for cj in &class_jobs {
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
                choices.insert(cj.index, (c, id));
                class_cached += 1;
                continue;
            }
            class_keys.insert(cj.index, key);
            let client = verifier.client.clone();
            let (bytes, options) = (cj.bytes.clone(), cj.options.clone());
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
                    choices.insert(index, (c, id));
                }
                Ok(Err(e)) => {
                    class_fatal.get_or_insert(StageError::fatal_from("the verifier stopped", e));
                }
                Err(e) => {
                    class_fatal.get_or_insert(StageError::fatal_from("a verifier task failed", e));
                }
            }
        }
        // What was answered is kept, also for the rerun after a fatal error; failures are not.
        let mut class_changed = false;
        for (index, key) in &class_keys {
            if let Some((c, _)) = choices.get(index)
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
        if let Some(e) = class_fatal {
            return Err(e);
        }
        let class_answer = |cj: &ClassJob| {
            let (c, id) = &choices[&cj.index];
            ClassAnswer {
                candidates: cj.options.clone(),
                chosen: c.chosen.clone(),
                label_id: *id,
                reply: c.reply.clone(),
                error: c.error.clone(),
            }
        };
        let mut lines = String::new();
        let mut keep: Vec<Option<u32>> = vec![None; masks.len()];
        let mut counts = VerifyRecord {
            labelled: jobs.len() as u64,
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
            class_cached,
            newly_labelled: 0,
        };
        counts.failed += choices.values().filter(|(c, _)| c.error.is_some()).count() as u64;
        for o in asked.values() {
            counts.prompt_tokens += o.usage.prompt_tokens;
            counts.completion_tokens += o.usage.completion_tokens;
        }
        for (job, _) in &jobs {
            let (answer, error, cached, usage, server) = match asked.get(&job.index) {
                Some(o) => (Answer::from(o), o.error.clone(), false, Some(o.usage), Some(o.server)),
                None => (cache[&job.key].answer.clone(), None, true, None, None),
            };
            let relabelled = class_jobs
                .iter()
                .find(|cj| cj.index == job.index && cj.crop_rel.is_none())
                .map(class_answer);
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
            let rec = VerdictRecord {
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
            };
            let line = serde_json::to_string(&rec)
                .map_err(|e| StageError::fatal_from("serialising a verdict", e))?;
            lines.push_str(&line);
            lines.push('\n');
        }
        out.write(artifacts::VERDICTS.rel(), lines.as_bytes())?;
        if self.p.label_unlabelled {
            let mut text = String::new();
            for cj in class_jobs.iter().filter(|cj| cj.crop_rel.is_some()) {
                let answer = class_answer(cj);
                if let Some(id) = answer.label_id {
                    keep[cj.index] = Some(id);
                    counts.newly_labelled += 1;
                }
                let rec = LabelledRecord {
                    mask: records[cj.index].id,
                    answer,
                    crop: cj.crop_rel.clone().unwrap_or_default(),
                };
                let line = serde_json::to_string(&rec)
                    .map_err(|e| StageError::fatal_from("serialising a class answer", e))?;
                text.push_str(&line);
                text.push('\n');
            }
            out.write(artifacts::LABELLED.rel(), text.as_bytes())?;
        }
        // A curator's decisions win over the verifier (`curate review`).
        if let Some(ov) = crate::overrides::ItemOverrides::read(&item.dir)
            .map_err(|e| StageError::item_from("reading the item's overrides", e))?
        {
            let ids: Vec<u32> = records.iter().map(|r| r.id).collect();
            let matched: Vec<Option<u32>> = matches.masks.iter().map(|m| m.label).collect();
            ov.apply(&ids, &matched, &mut keep);
        }
        let refs: Vec<&BitMask> = masks.iter().collect();
        let (class_map, inst_map) = super::matching::core::compose(&refs, &keep, w, h);
        let sem = projection::Gray8::from_raw(w, h, class_map)
            .map_err(|e| StageError::item_from("the verified label map", e))?;
        let (sem_rel, inst_rel) =
            (artifacts::SEMANTIC_VERIFIED.rel(), artifacts::INSTANCES_VERIFIED.rel());
        out.write(sem_rel, &png_gray(sem_rel, &sem)?)?;
        out.write(inst_rel, &png_gray16(inst_rel, w, h, &inst_map)?)?;
        let summary = VerifySummary {
            failed: counts.failed,
            kept: counts.kept,
            removed: counts.removed,
            unparsed: counts.unparsed,
            relabelled: counts.relabelled,
            reconfirmed: counts.reconfirmed,
            newly_labelled: counts.newly_labelled,
        };
        out.write(artifacts::VERIFY_SUMMARY.rel(), &to_json(&summary)?)?;
        let (failed, labelled) = (counts.failed, counts.labelled);
        let stats = Stats::of(&counts)?;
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

impl VerifyStage {
    fn save_cache(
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
fn read_cache<T: serde::de::DeserializeOwned>(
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
fn write_cache<T: Serialize>(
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

/// One class question to ask.
struct ClassJob {
    index: usize,
    options: Vec<String>,
    bytes: Vec<u8>,
    /// The crop written for an unlabelled mask (`None`: a relabel of a verified mask).
    crop_rel: Option<String>,
}

/// Class id → name, from the regions and second-best matches of `matches.json`.
fn class_names(m: &crate::stages::matching::Matches) -> BTreeMap<u32, String> {
    let mut names: BTreeMap<u32, String> =
        m.regions.iter().map(|r| (r.class_id, r.class.clone())).collect();
    for s in m.masks.iter().filter_map(|k| k.second.as_ref()) {
        names.entry(s.class_id).or_insert_with(|| s.class.clone());
    }
    names
}

/// Share of a mask's pixels a crop class must cover inside it to be a candidate.
const CANDIDATE_SHARE: f64 = 0.05;

/// A crop as the verifier sends it: PNG, or JPEG at quality 92; with its file extension.
fn encode_crop(img: &projection::Rgb8, png: bool) -> Result<(Vec<u8>, &'static str), StageError> {
    Ok(if png { (png_rgb("crop", img)?, "png") } else { (jpeg_rgb("crop", img, 92)?, "jpg") })
}

/// Most classes offered besides "none of these".
const MAX_CANDIDATES: usize = 5;

/// The classes a mask could be: its own label first when `with_own` (an Incorrect verdict's
/// class question, so a right label the judge erred on can stay), then its second-best
/// match, then the classes the crops gave inside it (the raw map, each covering at least
/// [`CANDIDATE_SHARE`] of it, largest first), then "none of these". Only "none of these"
/// when there is no other.
fn candidates(
    m: &crate::stages::matching::MaskInfo,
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

/// One labelled mask to verify.
struct Job {
    index: usize,
    label: String,
    label_id: u32,
    key: String,
    crop_rel: String,
}
