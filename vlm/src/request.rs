//! Request bodies for `POST {base}/chat/completions`.

use base64::Engine;
use serde_json::{Value, json};

use crate::policy::wire_seed;
use crate::profile::ServerKind;

/// Explicit sampling parameters (servers' defaults differ, so every one is always sent).
#[derive(Debug, Clone, PartialEq)]
pub struct Sampling {
    /// Temperature.
    pub temperature: f64,
    /// Nucleus sampling.
    pub top_p: f64,
    /// Completion token cap.
    pub max_tokens: u32,
    /// Seed (sent modulo 2^31, the range every server takes).
    pub seed: u64,
    /// Top-k (sent only when set: the greedy default's body is unchanged).
    pub top_k: Option<u32>,
    /// Presence penalty (sent only when set).
    pub presence_penalty: Option<f64>,
}

impl Sampling {
    /// Greedy decoding with these limits: no top-k, no presence penalty.
    pub fn greedy(temperature: f64, top_p: f64, max_tokens: u32, seed: u64) -> Sampling {
        Sampling { temperature, top_p, max_tokens, seed, top_k: None, presence_penalty: None }
    }
}

/// Named sampling presets (`verify.sampling`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The configured temperature and top_p as they are (the defaults, 0 and 1: greedy, the
    /// paper's setting as curate reproduces it).
    Greedy,
    /// The Qwen3-VL model card's Instruct settings: temperature 0.7, top_p 0.8, top_k 20,
    /// presence_penalty 1.5.
    Qwen3VlInstruct,
    /// The Qwen3-VL model card's Thinking settings: temperature 0.6, top_p 0.95, top_k 20,
    /// and room for a long trace: at least [`THINKING_MAX_TOKENS`].
    Qwen3VlThinking,
}

/// The completion budget of the Thinking preset: a trace that reasons about one crop and
/// ends with the answer fits, so the follow-up is the exception (a cut trace is
/// `finish_reason: "length"` and goes to the follow-up).
pub const THINKING_MAX_TOKENS: u32 = 8192;

impl Preset {
    /// The sampling this preset sends; `temperature`, `top_p` are the configured values
    /// (used by `Greedy` only), `max_tokens` the configured budget (a floor for Thinking).
    pub fn sampling(self, temperature: f64, top_p: f64, max_tokens: u32, seed: u64) -> Sampling {
        match self {
            Preset::Greedy => Sampling::greedy(temperature, top_p, max_tokens, seed),
            Preset::Qwen3VlInstruct => Sampling {
                temperature: 0.7,
                top_p: 0.8,
                max_tokens,
                seed,
                top_k: Some(20),
                presence_penalty: Some(1.5),
            },
            Preset::Qwen3VlThinking => Sampling {
                temperature: 0.6,
                top_p: 0.95,
                max_tokens: max_tokens.max(THINKING_MAX_TOKENS),
                seed,
                top_k: Some(20),
                presence_penalty: None,
            },
        }
    }
}

/// The follow-up's token budget for an instruct reply: one word, or `{"verdict": "…"}`.
pub const FOLLOWUP_MAX_TOKENS: u32 = 16;

/// Tokens a chat template adds for the follow-up's two extra messages and its generation
/// prompt, rounded up (Qwen's ChatML: `<|im_end|>\n<|im_start|>user\n … <|im_end|>\n
/// <|im_start|>assistant\n`, plus the empty think block a hybrid model's template writes
/// when thinking is off: about 16).
pub const FOLLOWUP_TEMPLATE_TOKENS: u32 = 32;

/// How much of the first reply the follow-up resends (bytes, its tail) and the follow-up's
/// `max_tokens`, so that the follow-up never needs more context than there is.
///
/// `room` is what the follow-up may add to the first request's prompt: the server's context
/// (`max_model_len`) less the first request's prompt tokens where both are known, else the
/// first request's `max_tokens` (vLLM accepted that prompt with that many completion tokens,
/// so they fit). The image and the question are sent again and count the same. A
/// byte-level BPE token (Qwen's tokenizer) covers at least one byte, so `n` bytes of text
/// are at most `n` tokens. An instruct reply gets [`FOLLOWUP_MAX_TOKENS`]; a thinking
/// model up to `max_tokens` (where the thinking switch is ignored, the constraint only
/// starts after its reasoning), at most three quarters of the room.
pub fn followup_room(room: u32, max_tokens: u32, thinking: bool) -> (usize, u32) {
    let fixed = crate::FOLLOWUP_PROMPT.len() as u32 + FOLLOWUP_TEMPLATE_TOKENS;
    let free = room.saturating_sub(fixed);
    let budget = if thinking {
        max_tokens.max(FOLLOWUP_MAX_TOKENS).min(free / 4 * 3).max(FOLLOWUP_MAX_TOKENS.min(free))
    } else {
        FOLLOWUP_MAX_TOKENS.min(free)
    };
    ((free - budget) as usize, budget)
}

fn data_url(image: &[u8], mime: &str) -> String {
    format!("data:{mime};base64,{}", base64::engine::general_purpose::STANDARD.encode(image))
}

/// The verification request: one user message with the image and the question.
pub fn chat_body(model: &str, image: &[u8], mime: &str, question: &str, s: &Sampling) -> Value {
    let mut body = json!({
        "model": model,
        "messages": [{
            "role": "user",
            "content": [
                {"type": "image_url", "image_url": {"url": data_url(image, mime)}},
                {"type": "text", "text": question},
            ],
        }],
        "temperature": s.temperature,
        "top_p": s.top_p,
        "max_tokens": s.max_tokens,
        "seed": wire_seed(s.seed),
        "stream": false,
    });
    if let Some(k) = s.top_k {
        body["top_k"] = json!(k);
    }
    if let Some(p) = s.presence_penalty {
        body["presence_penalty"] = json!(p);
    }
    body
}

/// The constrained follow-up: the same conversation, the model's answer (or, when it had
/// none, its reasoning) as `prior`, and a request for one word, constrained to "Correct" or
/// "Incorrect" with `server`'s own mechanism and thinking turned off where the server takes
/// the switch. `max_tokens` and how much of the reply `prior` may hold come from
/// [`followup_room`].
pub fn followup_body(
    first: &Value,
    prior: &str,
    s: &Sampling,
    server: ServerKind,
    max_tokens: u32,
) -> Value {
    let mut body = first.clone();
    if let Some(msgs) = body.get_mut("messages").and_then(Value::as_array_mut) {
        msgs.push(json!({"role": "assistant", "content": prior}));
        msgs.push(json!({"role": "user", "content": crate::FOLLOWUP_PROMPT}));
    }
    body["max_tokens"] = json!(max_tokens);
    body["temperature"] = json!(0.0);
    body["top_p"] = json!(1.0);
    body["seed"] = json!(wire_seed(s.seed));
    // The follow-up is greedy: one constrained word.
    if let Some(b) = body.as_object_mut() {
        b.remove("top_k");
        b.remove("presence_penalty");
    }
    server.constraint().apply(&mut body);
    server.thinking_off(&mut body);
    body
}

/// A 64×64 grey PNG: the breaker's readiness probe carries an image, so that a server
/// started without vision (llama-server without `--mmproj`) cannot pass it.
pub const PROBE_PNG: &[u8] = &[
    0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48, 0x44, 0x52,
    0x00, 0x00, 0x00, 0x40, 0x00, 0x00, 0x00, 0x40, 0x08, 0x02, 0x00, 0x00, 0x00, 0x25, 0x0b, 0xe6,
    0x89, 0x00, 0x00, 0x00, 0x4b, 0x49, 0x44, 0x41, 0x54, 0x78, 0xda, 0xed, 0xcf, 0x31, 0x0d, 0x00,
    0x00, 0x0c, 0x03, 0xa0, 0x4a, 0xaf, 0xf4, 0x4a, 0xd8, 0xbd, 0x04, 0x1c, 0x90, 0x3e, 0x17, 0x01,
    0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01,
    0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01,
    0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x81, 0xcb, 0x00,
    0x1f, 0x3e, 0x01, 0x69, 0xe6, 0x7d, 0x4c, 0x9c, 0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e, 0x44,
    0xae, 0x42, 0x60, 0x82,
];

/// The readiness probe: the probe image, one token.
pub fn probe_body(model: &str) -> Value {
    let s = Sampling::greedy(0.0, 1.0, 1, 0);
    chat_body(model, PROBE_PNG, "image/png", "Is this image \"blank\"? Reply with one word.", &s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sampling() -> Sampling {
        Sampling::greedy(0.0, 1.0, 512, 7)
    }

    #[test]
    fn request_body_snapshot() {
        let body = chat_body(
            "Qwen/Qwen3-VL-8B-Instruct",
            b"\xff\xd8jpeg",
            "image/jpeg",
            "Is it a \"chair\"?",
            &sampling(),
        );
        insta::assert_json_snapshot!("chat_body", body);
    }

    #[test]
    fn followup_snapshots() {
        let first = chat_body("m", b"png", "image/png", "q", &sampling());
        for server in ServerKind::ALL {
            insta::assert_json_snapshot!(
                format!("followup_{server}"),
                followup_body(&first, "The region is a sofa.", &sampling(), server, 16)
            );
        }
    }

    #[test]
    fn the_follow_up_fits_where_the_first_request_fit() {
        let fixed = crate::FOLLOWUP_PROMPT.len() + FOLLOWUP_TEMPLATE_TOKENS as usize;
        // Only the first request's max_tokens is known: the follow-up adds at most that.
        for thinking in [false, true] {
            for max_tokens in [256, 512, 4096] {
                let (prior, budget) = followup_room(max_tokens, max_tokens, thinking);
                assert!(prior + fixed + budget as usize <= max_tokens as usize);
                assert!(budget >= FOLLOWUP_MAX_TOKENS, "{max_tokens} {thinking}: {budget}");
            }
        }
        assert_eq!(followup_room(512, 512, false), (512 - 16 - 77, 16));
        // A thinking model keeps room to finish, most of it for its answer.
        let (prior, budget) = followup_room(512, 512, true);
        assert!(budget >= 256 && prior >= 64, "{prior} {budget}");
        // With the context known, a thinking model gets its whole max_tokens.
        let (prior, budget) = followup_room(8192 - 300, 512, true);
        assert_eq!(budget, 512);
        assert_eq!(prior, 8192 - 300 - 512 - fixed);
        // No room at all: nothing resent, nothing asked beyond what fits.
        assert_eq!(followup_room(10, 512, true), (0, 0));
    }

    #[test]
    fn presets_send_the_model_cards_values_and_greedy_sends_none_of_them() {
        let greedy =
            chat_body("m", b"x", "image/png", "q", &Preset::Greedy.sampling(0.0, 1.0, 512, 0));
        assert!(greedy.get("top_k").is_none() && greedy.get("presence_penalty").is_none());
        let s = Preset::Qwen3VlInstruct.sampling(0.0, 1.0, 512, 0);
        let b = chat_body("m", b"x", "image/png", "q", &s);
        assert_eq!(
            (&b["temperature"], &b["top_p"], &b["top_k"], &b["presence_penalty"], &b["max_tokens"]),
            (&json!(0.7), &json!(0.8), &json!(20), &json!(1.5), &json!(512))
        );
        let t = Preset::Qwen3VlThinking.sampling(0.0, 1.0, 512, 0);
        let b = chat_body("m", b"x", "image/png", "q", &t);
        assert_eq!(
            (&b["temperature"], &b["top_p"], &b["top_k"]),
            (&json!(0.6), &json!(0.95), &json!(20))
        );
        assert_eq!(b["max_tokens"], THINKING_MAX_TOKENS, "a thinking trace gets room");
        assert!(b.get("presence_penalty").is_none());
        let f = followup_body(&b, "…", &t, ServerKind::Vllm, FOLLOWUP_MAX_TOKENS);
        assert!(f.get("top_k").is_none(), "the follow-up is greedy");
    }

    #[test]
    fn the_probe_image_is_a_png_and_large_seeds_are_reduced() {
        assert!(
            PROBE_PNG.starts_with(b"\x89PNG\r\n\x1a\n") && PROBE_PNG.ends_with(b"IEND\xaeB`\x82")
        );
        let s = Sampling { seed: u64::MAX, ..sampling() };
        assert_eq!(chat_body("m", b"x", "image/png", "q", &s)["seed"], 2_147_483_647);
    }
}
