//! What `verify` writes: each labelled mask's crop, `verdicts.jsonl`, `labelled.jsonl`
//! (`label_unlabelled`), the verified label and instance maps, `summary.json`, and its record
//! in `stage.json`.

use serde::{Deserialize, Serialize};
use vlm::{ServerKind, Usage, Verdict};

use crate::artifacts::{Artifact, Bytes, Gray16Png, GrayPng, Json, Jsonl};
use crate::stage_id::StageId;
use crate::stages::RecordDecl;

/// `verify/verdicts.jsonl`.
pub static VERDICTS: Artifact<Jsonl<VerdictRecord>> =
    Artifact::new(StageId::Verify, "verdicts.jsonl");
/// `verify/labelled.jsonl`: unlabelled masks asked the class question
/// (`verify.label_unlabelled`; absent otherwise).
pub static LABELLED: Artifact<Jsonl<LabelledRecord>> =
    Artifact::new(StageId::Verify, "labelled.jsonl");
/// `verify/semantic_verified.png`.
pub static SEMANTIC_VERIFIED: Artifact<GrayPng> =
    Artifact::new(StageId::Verify, "semantic_verified.png");
/// `verify/instances_verified.png`.
pub static INSTANCES_VERIFIED: Artifact<Gray16Png> =
    Artifact::new(StageId::Verify, "instances_verified.png");
/// `verify/summary.json`.
pub static VERIFY_SUMMARY: Artifact<Json<VerifySummary>> =
    Artifact::new(StageId::Verify, "summary.json");

/// `verify/crops/<mask>.<ext>`: the red-outlined crop shown to the verifier.
pub fn verify_crop(mask: u32, ext: &str) -> Artifact<Bytes> {
    Artifact::indexed(StageId::Verify, format!("crops/{mask}.{ext}"))
}

/// The `verify` record in `stage.json`.
pub static RECORD: RecordDecl<VerifyRecord> = RecordDecl::new(StageId::Verify);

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
    /// Labelled masks not asked: they take an earlier panorama's verdict
    /// (`share_across_views`; the requests saved).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub shared: u64,
}

/// One line of `verdicts.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerdictRecord {
    /// Mask id.
    pub mask: u32,
    /// Class name asked about.
    pub label: String,
    /// Class id.
    pub label_id: u32,
    /// correct, incorrect, unparsed or failed.
    pub verdict: Verdict,
    /// Whether the mask is dropped from the verified map.
    pub removed: bool,
    /// The model's full reply.
    pub reply: String,
    /// Reasoning the server returned separately.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reasoning: Option<String>,
    /// `finish_reason` of the last reply.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finish_reason: Option<String>,
    /// Model name.
    pub model: String,
    /// Milliseconds from the first attempt to the answer (when it was asked).
    pub latency_ms: u64,
    /// HTTP attempts (when it was asked).
    pub attempts: u32,
    /// Whether the constrained follow-up was needed.
    pub followup: bool,
    /// Taken from the verdict cache (not asked in this run).
    pub cached: bool,
    /// The crop, relative to the item directory.
    pub crop: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Tokens the server reported (when it was asked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub usage: Option<Usage>,
    /// The server profile that answered (when it was asked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub server: Option<ServerKind>,
    /// The class question asked after an Incorrect verdict (`on_incorrect = "relabel"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relabel: Option<ClassAnswer>,
}

/// The class question about one mask and its answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassAnswer {
    /// The options offered, "none of these" last.
    pub candidates: Vec<String>,
    /// The option chosen (`None`: the request failed or named no option).
    pub chosen: Option<String>,
    /// The class id the mask now has (`None`: removed).
    pub label_id: Option<u32>,
    /// The model's reply.
    pub reply: String,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// One line of `labelled.jsonl` (`verify.label_unlabelled`): an unlabelled mask asked the
/// class question.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelledRecord {
    /// Mask id.
    pub mask: u32,
    /// The question and its answer.
    #[serde(flatten)]
    pub answer: ClassAnswer,
    /// The crop, relative to the item directory.
    pub crop: String,
}

/// `summary.json`: the item's verdict counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerifySummary {
    /// Requests that failed (the masks are kept; a rerun asks again).
    pub failed: u64,
    /// Masks kept.
    pub kept: u64,
    /// Masks removed.
    pub removed: u64,
    /// Replies without a verdict.
    pub unparsed: u64,
    /// Masks judged Incorrect that took another class (`on_incorrect = "relabel"`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub relabelled: u64,
    /// Masks judged Incorrect whose class question chose their own label: kept as they were.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub reconfirmed: u64,
    /// Unlabelled masks that took a class (`label_unlabelled`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub newly_labelled: u64,
    /// Masks that take an earlier panorama's verdict (`share_across_views`): kept here,
    /// decided by `consensus`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub shared: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}
