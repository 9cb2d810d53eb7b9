//! Test equipment, never used by the product: a loopback OpenAI-compatible chat server that
//! judges the red-outlined region of the synthetic world's images against the label it is
//! asked about, with fault injection (SPEC section 11).
//!
//! The judge knows the synthetic palette (`curate::synth::CLASSES`): it classifies the
//! pixels beside the red contour by chromaticity and takes the class found along most of
//! the contour as the object the contour encloses (the outside varies along a contour, the
//! inside does not); ties go to the class enclosed by the contour.

mod http;
mod judge;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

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
    /// Refuse vLLM's `structured_outputs` with 400 (as SGLang would).
    NoChoiceSupport,
    /// A reply full of HTML (a `<script>` and an `onerror` handler) ending in "Incorrect":
    /// what a report must show as text and never run.
    Html,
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
        let (mut retry_after, mut ms) = (1u64, 100u64);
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

/// Shared server state.
pub struct State {
    /// The model name served.
    pub model: String,
    /// Base latency of every answer, ms.
    pub latency_ms: AtomicU64,
    rules: Mutex<Vec<Rule>>,
    fixed_reply: Mutex<Option<String>>,
    chat_requests: AtomicU64,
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
    /// Starts a server on `127.0.0.1:port` (0 = any) on its own runtime thread.
    pub fn start(port: u16, model: &str) -> std::io::Result<TestServer> {
        let rt =
            tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
        let state = Arc::new(State {
            model: model.to_string(),
            latency_ms: AtomicU64::new(0),
            rules: Mutex::new(Vec::new()),
            fixed_reply: Mutex::new(None),
            chat_requests: AtomicU64::new(0),
            labels_asked: Mutex::new(Vec::new()),
        });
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
        if let Ok(mut l) = self.state.labels_asked.lock() {
            l.clear();
        }
    }

    /// Labels asked about, in arrival order.
    pub fn labels_asked(&self) -> Vec<String> {
        self.state.labels_asked.lock().map(|l| l.clone()).unwrap_or_default()
    }
}
