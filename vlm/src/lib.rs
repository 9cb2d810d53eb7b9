//! An OpenAI-compatible chat client for verifying a label against an image: one request per
//! question, explicit sampling, bounded concurrency, readiness waits, server profiles
//! (vLLM, SGLang, llama-server, Ollama, generic), retries with jittered backoff honouring
//! `Retry-After`, a circuit breaker, capped replies, and the verdict parser.
//!
//! It knows nothing of masks or datasets: its input is an image and a question. What each
//! server honours, lists and answers is in `docs/verify.md` ("Serving Qwen3-VL"), with the
//! upstream sources it was read from in `docs/vlm-servers.md`.

mod client;
mod error;
mod parse;
pub mod policy;
mod profile;
mod request;
mod text;

pub use client::choose::{Choice, class_question, read_choice};
pub use client::{Client, ClientConfig, EndpointHealth, Health, Outcome, Usage, Verdict};
pub use error::VlmError;
pub use parse::{Parsed, answer_text, parse_verdict, strip_think};
pub use profile::{
    Constraint, Listing, REASONING_MAX_CHARS, ServerKind, alternatives_regex, answer_schema,
    class_schema,
};
pub use request::{
    FOLLOWUP_MAX_TOKENS, FOLLOWUP_TEMPLATE_TOKENS, PROBE_PNG, Preset, Sampling,
    THINKING_MAX_TOKENS, chat_body, followup_body, followup_room, probe_body,
};
pub use text::{bound_text, tail_text};

/// The paper's verifier prompt (PanoSeg3R appendix, "VLM Filtering"), verbatim; `{lbl}` is
/// replaced by the class name.
pub const PAPER_PROMPT: &str = "Look at the region outlined in RED in this indoor room photo.\n\nThink step by step:\n\n1. Identify the object primarily enclosed by the outlined region.\n\n2. Determine whether \"{lbl}\" is a reasonable semantic label for that object based on its appearance and the surrounding scene.\n\n3. Answer \"Correct\" or \"Incorrect\".";

/// The follow-up question when a reply has no verdict.
pub const FOLLOWUP_PROMPT: &str = "Final answer, one word: Correct or Incorrect.";
