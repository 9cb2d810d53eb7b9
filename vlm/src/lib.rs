//! An OpenAI-compatible chat client for verifying a label against an image: one request per
//! question, explicit sampling, bounded concurrency, retries with jittered backoff honouring
//! `Retry-After`, a health and model check, a circuit breaker, and the verdict parser.
//!
//! It knows nothing of masks or datasets: its input is an image and a question. It works
//! with vLLM, SGLang, llama.cpp server and Ollama (`/v1`): their response and error shapes
//! are all read leniently (`reference/vlm-serving.md`).

mod client;
mod error;
mod parse;
mod request;

pub use client::{Client, ClientConfig, Health, Outcome, Verdict};
pub use error::VlmError;
pub use parse::{Parsed, parse_verdict, strip_think};
pub use request::{Constraint, Sampling, chat_body, followup_body};

/// The paper's verifier prompt (PanoSeg3R appendix, "VLM Filtering"), verbatim; `{lbl}` is
/// replaced by the class name.
pub const PAPER_PROMPT: &str = "Look at the region outlined in RED in this indoor room photo.\n\nThink step by step:\n\n1. Identify the object primarily enclosed by the outlined region.\n\n2. Determine whether \"{lbl}\" is a reasonable semantic label for that object based on its appearance and the surrounding scene.\n\n3. Answer \"Correct\" or \"Incorrect\".";

/// The follow-up question when a reply has no verdict.
pub const FOLLOWUP_PROMPT: &str = "Final answer, one word: Correct or Incorrect.";
