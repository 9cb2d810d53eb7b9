//! Test equipment, never used by the product: a loopback OpenAI-compatible chat server that
//! judges the red-outlined region of the synthetic world's images against the label it is
//! asked about, with fault injection (docs/verify.md, "The test server").
//!
//! Each [`Profile`] behaves like one real server as far as the client can tell (see
//! `docs/vlm-servers.md` for the sources): its `/models` listing and
//! `owned_by`, its error bodies, which follow-up constraint it honours (the others are
//! silently ignored, as the real servers do), where thinking replies put their reasoning,
//! how it behaves while loading, and its model-name rules.
//!
//! The judge knows the synthetic palette (`curate::api::CLASSES`): it classifies the
//! pixels beside the red contour by chromaticity and takes the class found along most of
//! the contour as the object the contour encloses (the outside varies along a contour, the
//! inside does not); ties go to the class enclosed by the contour.

mod http;
mod judge;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub use judge::{Judgement, judge};

/// One kind of misbehaviour.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// Answer after this many milliseconds (added to the base latency).
    Latency(u64),
    /// 429 with `Retry-After: s`.
    TooManyRequests(u64),
    /// An HTTP error status with a JSON error body (500, 503, 400…).
    Status(u16),
    /// 200 with a body that is not JSON.
    MalformedJson,
    /// 200 with `content: null`.
    NullContent,
    /// 200, `finish_reason: "length"`, the reply cut before the verdict.
    Truncated,
    /// A reply without any verdict word.
    NoVerdict,
    /// Never answer (the client's timeout must fire).
    Hang,
    /// Close the connection without answering.
    Drop,
    /// Refuse vLLM's `structured_outputs` with 400. Legacy: no real server does this (they
    /// drop unknown fields); kept for old scripts.
    NoChoiceSupport,
    /// A 200 reply of this many bytes (ending in the verdict): the client's cap must hold.
    Huge(u64),
    /// A reply full of HTML (a `<script>` and an `onerror` handler) ending in "Incorrect":
    /// what a report must show as text and never run.
    Html,
    /// A reply of `bytes` bytes (default 480) with no verdict in it.
    Ramble(u64),
}

/// When a fault applies, by the server's request counter `n` (0-based, chat requests only).
#[derive(Debug, Clone, PartialEq)]
pub enum When {
    /// Every request.
    Always,
    /// Requests with `n % k == 0`.
    EveryNth(u64),
    /// The first `k` requests.
    FirstN(u64),
    /// Requests whose question mentions this label (in quotes).
    Label(String),
}

/// A fault and when it applies.
#[derive(Debug, Clone, PartialEq)]
pub struct Rule {
    /// What.
    pub fault: Fault,
    /// When.
    pub when: When,
}

impl Rule {
    /// Parses `kind[:every=K|:first=K|:label=NAME][:retry_after=S][:ms=N]`, e.g.
    /// `429:every=3:retry_after=1`, `latency:ms=200`, `hang:label=door`, `500:first=4`.
    pub fn parse(spec: &str) -> Result<Rule, String> {
        let mut parts = spec.split(':');
        let kind = parts.next().unwrap_or_default();
        let mut when = When::Always;
        let (mut retry_after, mut ms, mut bytes) = (1u64, 100u64, 10u64 << 20);
        for p in parts {
            let (k, v) =
                p.split_once('=').ok_or_else(|| format!("bad fault option `{p}` in `{spec}`"))?;
            let num = || v.parse::<u64>().map_err(|_| format!("bad number `{v}` in `{spec}`"));
            match k {
                "every" => when = When::EveryNth(num()?.max(1)),
                "first" => when = When::FirstN(num()?),
                "label" => when = When::Label(v.to_string()),
                "retry_after" => retry_after = num()?,
                "ms" => ms = num()?,
                "bytes" => bytes = num()?,
                _ => return Err(format!("unknown fault option `{k}` in `{spec}`")),
            }
        }
        let fault = match kind {
            "latency" => Fault::Latency(ms),
            "429" => Fault::TooManyRequests(retry_after),
            "malformed" => Fault::MalformedJson,
            "null" => Fault::NullContent,
            "length" => Fault::Truncated,
            "noverdict" => Fault::NoVerdict,
            "hang" => Fault::Hang,
            "drop" => Fault::Drop,
            "nochoice" => Fault::NoChoiceSupport,
            "html" => Fault::Html,
            "huge" => Fault::Huge(bytes),
            "ramble" => Fault::Ramble(if bytes == 10 << 20 { 480 } else { bytes }),
            s => Fault::Status(s.parse().map_err(|_| format!("unknown fault `{s}`"))?),
        };
        Ok(Rule { fault, when })
    }

    fn applies(&self, n: u64, question: &str) -> bool {
        match &self.when {
            When::Always => true,
            When::EveryNth(k) => n.is_multiple_of(*k),
            When::FirstN(k) => n < *k,
            When::Label(l) => question.contains(&format!("\"{l}\"")),
        }
    }
}

/// The error model: whether a judge erring on `rate` of the questions errs on this one. A
/// seeded hash of the image, the question and `salt` (the kind of question) decides, so the
/// same question errs the same way on every run.
pub fn errs(rate: f64, seed: u64, image: &[u8], question: &str, salt: &str) -> bool {
    if rate <= 0.0 {
        return false;
    }
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    for b in image.iter().chain(question.as_bytes()).chain(salt.as_bytes()) {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    ((h >> 11) as f64 / (1u64 << 53) as f64) < rate
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_error_model_errs_on_its_share_the_same_way_every_time() {
        let n = 4000;
        let erring = (0..n)
            .filter(|i| super::errs(0.2, 7, format!("img{i}").as_bytes(), "q", "verdict"))
            .count();
        assert!((700..=900).contains(&erring), "{erring} of {n} at 20%");
        let again = (0..n)
            .filter(|i| super::errs(0.2, 7, format!("img{i}").as_bytes(), "q", "verdict"))
            .count();
        assert_eq!(erring, again, "seeded");
        let other_seed = (0..n)
            .filter(|i| {
                super::errs(0.2, 7, format!("img{i}").as_bytes(), "q", "verdict")
                    != super::errs(0.2, 8, format!("img{i}").as_bytes(), "q", "verdict")
            })
            .count();
        assert!(other_seed > 100, "another seed errs on other questions");
        assert!(!super::errs(0.0, 7, b"x", "q", "verdict"));
        assert!(super::errs(1.0, 7, b"x", "q", "verdict"));
    }
}

/// Which real server the test server behaves like.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// The original test server: `owned_by: "curate-testkit"`, honours `response_format`.
    Generic,
    /// vLLM: `owned_by: "vllm"`, `structured_outputs.choice`, reasoning in `reasoning`,
    /// exact served names, the port closed while loading.
    Vllm,
    /// SGLang: `owned_by: "sglang"`, top-level `regex`, `reasoning_content`, flat error
    /// bodies, model name not checked, the port closed while loading.
    Sglang,
    /// llama-server: `owned_by: "llamacpp"`, aliases, `response_format` with a nested
    /// `json_schema.schema` only, `reasoning_content`, the model name ignored, 503 "Loading
    /// model" on every route while loading, 500 for images without `--mmproj`.
    Llamacpp,
    /// Ollama `/v1`: `owned_by: "library"`, `/api/version`, `name:tag` (no tag = `:latest`),
    /// `response_format` JSON schema, thinking off with `reasoning_effort: "none"`, one
    /// request at a time, the model loaded by the first request, 503 without `Retry-After`
    /// when more than `max_queue` requests wait for it.
    Ollama,
}

impl Profile {
    /// Parses `generic|vllm|sglang|llamacpp|ollama`.
    pub fn parse(s: &str) -> Result<Profile, String> {
        Ok(match s {
            "generic" | "openai" => Profile::Generic,
            "vllm" => Profile::Vllm,
            "sglang" => Profile::Sglang,
            "llamacpp" | "llama-server" => Profile::Llamacpp,
            "ollama" => Profile::Ollama,
            _ => {
                return Err(format!(
                    "unknown profile `{s}` (generic, vllm, sglang, llamacpp, ollama)"
                ));
            }
        })
    }
}

/// How the model answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Qwen3-VL Instruct: the three steps, then the verdict.
    Instruct,
    /// Qwen3-VL Thinking: a reasoning trace that quotes both words (and leans the wrong way
    /// first), then the final answer.
    Thinking,
}

/// How the test server starts and behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerOptions {
    /// The server it behaves like.
    pub profile: Profile,
    /// Instruct or thinking replies.
    pub style: Style,
    /// Thinking replies without a reasoning parser: the trace inline in `content`, ending in
    /// `</think>` (the opening tag is in the prompt).
    pub inline_think: bool,
    /// The chat template ignores the thinking-off switch (ollama/ollama#14798).
    pub ignores_thinking_off: bool,
    /// llama-server started without `--mmproj`: images are refused with a 500.
    pub no_vision: bool,
    /// Start-up: vLLM and SGLang keep the port closed, llama-server answers 503 "Loading
    /// model", Ollama loads the model on the first request, for this long.
    pub loading_ms: u64,
    /// Further names the model is served under (vLLM `--served-model-name`, llama-server
    /// `--alias`).
    pub aliases: Vec<String>,
    /// Ollama's `OLLAMA_MAX_QUEUE`.
    pub max_queue: usize,
    /// The context in tokens that vLLM and SGLang list (`max_model_len`) and enforce.
    pub max_model_len: u64,
    /// The judge errs on this share of questions, both ways (a right label judged
    /// Incorrect, a wrong one Correct, a class question answered with another option):
    /// decided per question by a hash of `error_seed`, the image and the question, so a
    /// rerun errs on the same ones.
    pub error_rate: f64,
    /// The share of right labels judged Incorrect, when it differs from `error_rate` (the
    /// paper's judge: 5.2%).
    pub error_rate_right: Option<f64>,
    /// The share of wrong labels judged Correct, when it differs from `error_rate` (the
    /// paper's judge: 80.3%, it removes 19.7% of the wrong masks).
    pub error_rate_wrong: Option<f64>,
    /// The error model's seed.
    pub error_seed: u64,
}

impl Default for ServerOptions {
    fn default() -> Self {
        ServerOptions {
            profile: Profile::Generic,
            style: Style::Instruct,
            inline_think: false,
            ignores_thinking_off: false,
            no_vision: false,
            loading_ms: 0,
            aliases: Vec::new(),
            max_queue: 512,
            max_model_len: 8192,
            error_rate: 0.0,
            error_rate_right: None,
            error_rate_wrong: None,
            error_seed: 0,
        }
    }
}

/// Shared server state.
pub struct State {
    /// The model name served.
    pub model: String,
    /// How it behaves.
    pub options: ServerOptions,
    ready_at: Instant,
    loaded: AtomicBool,
    pending: AtomicUsize,
    load: tokio::sync::Mutex<()>,
    runner: tokio::sync::Mutex<()>,
    followups: AtomicU64,
    followups_constrained: AtomicU64,
    followups_thinking_off: AtomicU64,
    schema_answers: AtomicU64,
    class_questions: AtomicU64,
    class_constrained: AtomicU64,
    /// Base latency of every answer, ms.
    pub latency_ms: AtomicU64,
    /// The context listed and enforced (starts at `options.max_model_len`).
    pub max_model_len: AtomicU64,
    rules: Mutex<Vec<Rule>>,
    fixed_reply: Mutex<Option<String>>,
    chat_requests: AtomicU64,
    context_refused: AtomicU64,
    context_cut: AtomicU64,
    labels_asked: Mutex<Vec<String>>,
}

/// A running server.
pub struct TestServer {
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its state.
    pub state: Arc<State>,
    _runtime: Option<tokio::runtime::Runtime>,
}

impl TestServer {
    /// Starts a generic server on `127.0.0.1:port` (0 = any) on its own runtime thread.
    pub fn start(port: u16, model: &str) -> std::io::Result<TestServer> {
        TestServer::start_with(port, model, ServerOptions::default())
    }

    /// Starts a server with these options. With a vLLM or SGLang profile and `loading_ms`,
    /// the port is closed until the "model" is loaded.
    pub fn start_with(
        port: u16,
        model: &str,
        options: ServerOptions,
    ) -> std::io::Result<TestServer> {
        let rt =
            tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
        let loading = Duration::from_millis(options.loading_ms);
        let closed_while_loading =
            matches!(options.profile, Profile::Vllm | Profile::Sglang) && options.loading_ms > 0;
        let state = Arc::new(State {
            model: model.to_string(),
            ready_at: Instant::now() + loading,
            loaded: AtomicBool::new(options.profile != Profile::Ollama || options.loading_ms == 0),
            pending: AtomicUsize::new(0),
            load: tokio::sync::Mutex::new(()),
            runner: tokio::sync::Mutex::new(()),
            followups: AtomicU64::new(0),
            followups_constrained: AtomicU64::new(0),
            followups_thinking_off: AtomicU64::new(0),
            max_model_len: AtomicU64::new(options.max_model_len),
            schema_answers: AtomicU64::new(0),
            class_questions: AtomicU64::new(0),
            class_constrained: AtomicU64::new(0),
            options,
            latency_ms: AtomicU64::new(0),
            rules: Mutex::new(Vec::new()),
            fixed_reply: Mutex::new(None),
            chat_requests: AtomicU64::new(0),
            context_refused: AtomicU64::new(0),
            context_cut: AtomicU64::new(0),
            labels_asked: Mutex::new(Vec::new()),
        });
        if closed_while_loading {
            // Find a free port, leave it closed, and listen once loaded.
            let addr = std::net::TcpListener::bind(("127.0.0.1", port))?.local_addr()?;
            let st = state.clone();
            rt.spawn(async move {
                tokio::time::sleep(loading).await;
                for _ in 0..50 {
                    if let Ok(l) = tokio::net::TcpListener::bind(addr).await {
                        http::serve(l, st).await;
                        return;
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            });
            return Ok(TestServer { addr, state, _runtime: Some(rt) });
        }
        let listener = rt.block_on(tokio::net::TcpListener::bind(("127.0.0.1", port)))?;
        let addr = listener.local_addr()?;
        rt.spawn(http::serve(listener, state.clone()));
        Ok(TestServer { addr, state, _runtime: Some(rt) })
    }

    /// `http://127.0.0.1:PORT/v1`.
    pub fn base_url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    /// Replaces the fault rules.
    pub fn set_rules(&self, rules: Vec<Rule>) {
        if let Ok(mut r) = self.state.rules.lock() {
            *r = rules;
        }
    }

    /// Answers every question with this text without judging the image (for throughput
    /// measurements, where the judge's CPU time would be measured instead of the client's).
    pub fn set_fixed_reply(&self, reply: Option<String>) {
        if let Ok(mut r) = self.state.fixed_reply.lock() {
            *r = reply;
        }
    }

    /// Sets the base latency.
    /// Changes the context the server lists and enforces.
    pub fn set_max_model_len(&self, tokens: u64) {
        self.state.max_model_len.store(tokens, Ordering::SeqCst);
    }

    pub fn set_latency_ms(&self, ms: u64) {
        self.state.latency_ms.store(ms, Ordering::SeqCst);
    }

    /// Chat requests received so far.
    pub fn chat_requests(&self) -> u64 {
        self.state.chat_requests.load(Ordering::SeqCst)
    }

    /// Resets the request counter and the list of labels asked.
    pub fn reset_counts(&self) {
        self.state.chat_requests.store(0, Ordering::SeqCst);
        for c in [
            &self.state.followups,
            &self.state.followups_constrained,
            &self.state.followups_thinking_off,
            &self.state.schema_answers,
            &self.state.class_questions,
            &self.state.class_constrained,
        ] {
            c.store(0, Ordering::SeqCst);
        }
        if let Ok(mut l) = self.state.labels_asked.lock() {
            l.clear();
        }
    }

    /// Follow-ups received, those that carried the profile's own constraint, and those that
    /// carried its thinking-off switch.
    pub fn followups(&self) -> (u64, u64, u64) {
        (
            self.state.followups.load(Ordering::SeqCst),
            self.state.followups_constrained.load(Ordering::SeqCst),
            self.state.followups_thinking_off.load(Ordering::SeqCst),
        )
    }

    /// Requests refused for their length (prompt and `max_tokens` over `max_model_len`).
    pub fn context_refusals(&self) -> u64 {
        self.state.context_refused.load(Ordering::SeqCst)
    }

    /// Requests whose completion was cut to what the context left (vLLM).
    pub fn context_cuts(&self) -> u64 {
        self.state.context_cut.load(Ordering::SeqCst)
    }

    /// First requests that carried the answer schema the way this profile reads it (and
    /// were answered by it).
    pub fn schema_answers(&self) -> u64 {
        self.state.schema_answers.load(Ordering::SeqCst)
    }

    /// Class questions received, and those constrained the way this profile reads it.
    pub fn class_questions(&self) -> (u64, u64) {
        (
            self.state.class_questions.load(Ordering::SeqCst),
            self.state.class_constrained.load(Ordering::SeqCst),
        )
    }

    /// Labels asked about, in arrival order.
    pub fn labels_asked(&self) -> Vec<String> {
        self.state.labels_asked.lock().map(|l| l.clone()).unwrap_or_default()
    }
}
