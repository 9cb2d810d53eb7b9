//! `[verify]`: the VLM verifier's keys (servers, sampling, retries, the breaker, answers).

use serde::{Deserialize, Serialize};

use super::{AnswerMode, ImageFormat, OnIncorrect, SamplingPreset, Server, Unparsed};

/// `[verify]`: the VLM verifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerifyConfig {
    /// Run the verifier.
    pub enabled: bool,
    /// OpenAI-compatible base URL(s), e.g. `http://127.0.0.1:8000/v1`.
    pub base_url: UrlList,
    /// Model name sent with each request.
    pub model: String,
    /// Environment variable holding the API key (never the key itself).
    pub api_key_env: String,
    /// Requests in flight.
    pub concurrency: u32,
    /// Longest side of the crop sent.
    pub max_side: u32,
    /// Margin around the mask's box, as a fraction of the box side.
    pub margin: f64,
    /// Sampling temperature.
    pub temperature: f64,
    /// Nucleus sampling.
    pub top_p: f64,
    /// Completion token cap.
    pub max_tokens: u32,
    /// Sampling seed.
    pub seed: u64,
    /// Request timeout, seconds.
    pub timeout_s: f64,
    /// Connect timeout, seconds.
    pub connect_timeout_s: f64,
    /// Retries after the first attempt.
    pub retries: u32,
    /// Policy for unparsed replies: `keep` or `remove`.
    pub unparsed: Unparsed,
    /// Prompt template; `{lbl}` is replaced by the class name. Empty = the paper's prompt.
    pub prompt: String,
    /// Image encoding of the crop: `jpeg` or `png`.
    pub image_format: ImageFormat,
    /// Consecutive failed requests that open the circuit breaker.
    pub breaker_threshold: u32,
    /// How long an open breaker waits for the server to recover, seconds.
    pub breaker_wait_s: f64,
    /// First retry delay, seconds (doubles per retry, jittered).
    pub backoff_base_s: f64,
    /// Longest retry delay, seconds (`Retry-After` is honoured up to the larger of this and 60 s).
    pub backoff_max_s: f64,
    /// With several endpoints: how long one that failed three times in a row is left out
    /// before it gets requests again, seconds.
    pub endpoint_cooldown_s: f64,
    /// The server's profile ("auto": from `/models`).
    pub server: Server,
    /// How long to wait for a server that is still loading (closed port, 503), seconds.
    pub ready_timeout_s: f64,
    /// Bytes read of one reply at most; a longer reply is a failed request.
    pub max_reply_bytes: u64,
    /// How the first reply is written: `free` (the paper's) or `schema` (JSON constrained
    /// to `{"reasoning", "answer"}`).
    pub answer: AnswerMode,
    /// Sampling preset: `greedy` (temperature/top_p as set), `qwen3-vl-instruct`,
    /// `qwen3-vl-thinking`.
    pub sampling: SamplingPreset,
    /// A mask judged Incorrect: `remove` (the paper) or `relabel` (ask which candidate class
    /// it is).
    pub on_incorrect: OnIncorrect,
    /// Also ask the class question about unlabelled masks that have candidates.
    pub label_unlabelled: bool,
    /// One verdict per 3D object: a mask that another panorama of its scene shows larger as
    /// the same object with the same label takes that mask's verdict instead of a request of
    /// its own; `consensus` applies it (docs/consensus.md). Needs depth and poses and
    /// `consensus.enabled`.
    pub share_across_views: bool,
    /// The share of a mask's sampled pixels seen in the other panorama that must fall on the
    /// other mask, and of the other's seen here on it, for the two to be one object.
    pub share_overlap: f64,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            base_url: UrlList(vec!["http://127.0.0.1:8000/v1".into()]),
            model: "Qwen/Qwen3-VL-8B-Instruct".into(),
            api_key_env: "CURATE_VLM_API_KEY".into(),
            concurrency: 32,
            max_side: 512,
            margin: 0.25,
            temperature: 0.0,
            top_p: 1.0,
            max_tokens: 512,
            seed: 0,
            timeout_s: 180.0,
            connect_timeout_s: 5.0,
            retries: 3,
            unparsed: Unparsed::Keep,
            prompt: String::new(),
            image_format: ImageFormat::Jpeg,
            breaker_threshold: 16,
            breaker_wait_s: 60.0,
            backoff_base_s: 0.5,
            backoff_max_s: 8.0,
            endpoint_cooldown_s: 30.0,
            server: Server::Auto,
            ready_timeout_s: 300.0,
            max_reply_bytes: 256 * 1024,
            answer: AnswerMode::Free,
            sampling: SamplingPreset::Greedy,
            on_incorrect: OnIncorrect::Remove,
            label_unlabelled: false,
            share_across_views: false,
            share_overlap: 0.6,
        }
    }
}

/// One URL or a list of URLs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "OneOrMany", into = "OneOrMany")]
pub struct UrlList(pub Vec<String>);

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

impl From<OneOrMany> for UrlList {
    fn from(v: OneOrMany) -> Self {
        match v {
            OneOrMany::One(s) => Self(vec![s]),
            OneOrMany::Many(v) => Self(v),
        }
    }
}

impl From<UrlList> for OneOrMany {
    fn from(v: UrlList) -> Self {
        if v.0.len() == 1 {
            Self::One(v.0.into_iter().next().unwrap_or_default())
        } else {
            Self::Many(v.0)
        }
    }
}
