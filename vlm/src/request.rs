//! Request bodies for `POST {base}/chat/completions`.

use base64::Engine;
use serde_json::{Value, json};

/// Explicit sampling parameters (servers' defaults differ, so every one is always sent).
#[derive(Debug, Clone, PartialEq)]
pub struct Sampling {
    /// Temperature.
    pub temperature: f64,
    /// Nucleus sampling.
    pub top_p: f64,
    /// Completion token cap.
    pub max_tokens: u32,
    /// Seed.
    pub seed: u64,
}

/// How the follow-up constrains the answer to the two words.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Constraint {
    /// vLLM's `structured_outputs.choice`.
    Choice,
    /// An OpenAI `response_format` JSON schema (SGLang, llama.cpp, Ollama, vLLM).
    JsonSchema,
}

fn data_url(image: &[u8], mime: &str) -> String {
    format!("data:{mime};base64,{}", base64::engine::general_purpose::STANDARD.encode(image))
}

/// The verification request: one user message with the image and the question.
pub fn chat_body(model: &str, image: &[u8], mime: &str, question: &str, s: &Sampling) -> Value {
    json!({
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
        "seed": s.seed,
        "stream": false,
    })
}

/// The constrained follow-up: the same conversation, the model's reply, and a request for
/// one word, constrained to "Correct" or "Incorrect".
pub fn followup_body(first: &Value, reply: &str, s: &Sampling, constraint: Constraint) -> Value {
    let mut body = first.clone();
    if let Some(msgs) = body.get_mut("messages").and_then(Value::as_array_mut) {
        msgs.push(json!({"role": "assistant", "content": reply}));
        msgs.push(json!({"role": "user", "content": crate::FOLLOWUP_PROMPT}));
    }
    body["max_tokens"] = json!(16);
    body["temperature"] = json!(0.0);
    body["top_p"] = json!(1.0);
    body["seed"] = json!(s.seed);
    match constraint {
        Constraint::Choice => {
            body["structured_outputs"] = json!({"choice": ["Correct", "Incorrect"]});
        }
        Constraint::JsonSchema => {
            body["response_format"] = json!({
                "type": "json_schema",
                "json_schema": {
                    "name": "verdict",
                    "schema": {
                        "type": "object",
                        "properties": {"verdict": {"type": "string", "enum": ["Correct", "Incorrect"]}},
                        "required": ["verdict"],
                    },
                },
            });
        }
    }
    body
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sampling() -> Sampling {
        Sampling { temperature: 0.0, top_p: 1.0, max_tokens: 512, seed: 7 }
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
        insta::assert_json_snapshot!(
            "followup_choice",
            followup_body(&first, "The region is a sofa.", &sampling(), Constraint::Choice)
        );
        insta::assert_json_snapshot!(
            "followup_json_schema",
            followup_body(&first, "…", &sampling(), Constraint::JsonSchema)
        );
    }
}
