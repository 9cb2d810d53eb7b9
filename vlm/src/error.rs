//! Errors of the verifier client: each one stops the stage (a request that merely failed is
//! an [`crate::Outcome`] with [`crate::Verdict::Failed`], not an error).

use std::sync::Arc;

/// What can go wrong talking to the server.
#[derive(Debug, Clone, thiserror::Error)]
pub enum VlmError {
    /// The server could not be reached at all (DNS, TLS, a host that does not answer).
    #[error(
        "VLM server {url} is unreachable: {detail}. Start it (e.g. `vllm serve Qwen/Qwen3-VL-8B-Instruct`) or point verify.base_url at a running one"
    )]
    Unreachable {
        /// The URL.
        url: String,
        /// What failed, in words.
        detail: String,
        /// The transport error.
        #[source]
        source: Option<Arc<reqwest::Error>>,
    },
    /// The server kept its port closed or answered "loading" (503) for the whole wait.
    #[error(
        "VLM server {url} is unreachable or still loading after {waited_s:.0} s ({last}); wait longer (verify.ready_timeout_s) or point verify.base_url at a running one"
    )]
    NotReady {
        /// The URL.
        url: String,
        /// Seconds waited.
        waited_s: f64,
        /// The last answer (connection refused, 503 "Loading model"…).
        last: String,
    },
    /// `base_url` does not lead to the OpenAI-compatible API (a 404 for the route).
    #[error("{url}: {what} answered 404 ({message}): {hint}")]
    WrongBaseUrl {
        /// The URL.
        url: String,
        /// The request (`GET /models`, `POST /chat/completions`).
        what: String,
        /// The server's message.
        message: String,
        /// What to change.
        hint: String,
    },
    /// The configured model is not served.
    #[error("model `{model}` is not served at {url} (it serves: {available}); set verify.model")]
    ModelNotFound {
        /// The model asked for.
        model: String,
        /// The URL.
        url: String,
        /// What the server lists.
        available: String,
    },
    /// The server takes no images (llama-server started without `--mmproj`).
    #[error(
        "VLM server {url} does not take images ({message}); start it with the vision projector (llama-server: --mmproj mmproj.gguf, or -hf with a repository that has one)"
    )]
    ImagesUnsupported {
        /// The URL.
        url: String,
        /// The server's message.
        message: String,
    },
    /// The server refused the API key.
    #[error(
        "{url} refused the request with {status} ({message}); set the API key in the environment variable named by verify.api_key_env"
    )]
    Unauthorized {
        /// The URL.
        url: String,
        /// HTTP status.
        status: u16,
        /// The server's message.
        message: String,
    },
    /// Too many consecutive failures and the server did not come back.
    #[error(
        "circuit breaker open after {failures} consecutive failures at {url}; the server did not recover within {waited_s:.0} s ({last})"
    )]
    BreakerOpen {
        /// The URL.
        url: String,
        /// Consecutive failures.
        failures: u32,
        /// Seconds waited for recovery.
        waited_s: f64,
        /// The last error.
        last: String,
    },
    /// The server answered nothing but "busy" (429/503) for longer than the breaker waits.
    #[error(
        "circuit breaker open: {url} has answered only busy (429/503) for {waited_s:.0} s ({last}); lower verify.concurrency or give the server more capacity"
    )]
    Overloaded {
        /// The URL.
        url: String,
        /// Seconds it has been busy.
        waited_s: f64,
        /// The last answer.
        last: String,
    },
    /// The server's context cannot hold a request: its `/models` lists a `max_model_len`
    /// below the first request's `max_tokens` plus its prompt, or it refused a request for
    /// its length (every request is about as long, so none would fit).
    #[error(
        "VLM server {url} has too small a context for the verifier's requests: {detail}; start it with a larger context (vLLM: --max-model-len, at least {needed} tokens) or lower verify.max_tokens"
    )]
    ContextTooSmall {
        /// The URL.
        url: String,
        /// What was found (the listed `max_model_len` and what a request needs, or the
        /// server's message).
        detail: String,
        /// Tokens one request needs at least, as far as the client can tell.
        needed: u64,
    },
    /// The client could not be built.
    #[error("building the HTTP client failed: {detail}")]
    Client {
        /// What failed.
        detail: String,
        /// The cause.
        #[source]
        source: Option<Arc<reqwest::Error>>,
    },
}
