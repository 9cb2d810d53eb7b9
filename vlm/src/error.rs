//! Errors of the verifier client.

/// What can go wrong talking to the server.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum VlmError {
    /// The server could not be reached at all.
    #[error(
        "VLM server {url} is unreachable: {detail}. Start it (e.g. `vllm serve Qwen/Qwen3-VL-8B-Instruct`) or point verify.base_url at a running one"
    )]
    Unreachable {
        /// The URL.
        url: String,
        /// The transport error.
        detail: String,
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
    /// The request is invalid (a 4xx other than 401/403/404/408/409/429).
    #[error("{url} rejected the request with {status}: {message}")]
    Rejected {
        /// The URL.
        url: String,
        /// HTTP status.
        status: u16,
        /// The server's message.
        message: String,
    },
}

impl VlmError {
    /// Errors after which no later request can succeed: the stage must stop.
    pub fn is_fatal(&self) -> bool {
        !matches!(self, VlmError::Rejected { .. })
    }
}
