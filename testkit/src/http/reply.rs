//! The body of a chat completion as each server shapes it: usage, reasoning fields, what
//! vLLM cuts, and what a request carries (prompt tokens, image, question, label).

use super::*;

/// What the server took of a request: its prompt tokens, and the completion tokens left
/// when vLLM cut `max_tokens` to what its context leaves.
pub(super) struct Req {
    pub(super) prompt: u64,
    pub(super) cap: Option<u64>,
}

pub(super) fn completion(state: &State, req: &Req, mut message: Value, finish: &str) -> String {
    let prompt = req.prompt;
    let mut finish = finish.to_string();
    if let Some(cap) = req.cap {
        // The reply stops after `cap` tokens (one a byte at the worst).
        let mut left = cap as usize;
        for k in ["reasoning", "reasoning_content", "content"] {
            if let Some(t) = message.get(k).and_then(Value::as_str).map(str::to_string) {
                if t.len() > left {
                    let mut cut = left;
                    while !t.is_char_boundary(cut) {
                        cut -= 1;
                    }
                    message[k] = json!(t[..cut]);
                    finish = "length".into();
                }
                left = left.saturating_sub(t.len());
            }
        }
    }
    let finish = finish.as_str();
    let words = |k: &str| {
        message.get(k).and_then(Value::as_str).map_or(0, |s| s.split_whitespace().count())
    };
    let completion_tokens =
        (words("content") + words("reasoning") + words("reasoning_content")) as u64;
    let mut resp = json!({
        "id": "chatcmpl-test", "object": "chat.completion", "created": 0, "model": state.model,
        "choices": [{"index": 0, "message": message, "finish_reason": finish}],
        "usage": {"prompt_tokens": prompt, "completion_tokens": completion_tokens, "total_tokens": prompt + completion_tokens},
    });
    if state.options.profile == Profile::Ollama {
        resp["system_fingerprint"] = json!("fp_ollama");
    }
    resp.to_string()
}

/// The assistant message with the reasoning where this server puts it.
pub(super) fn with_reasoning(state: &State, reasoning: &str, content: Option<&str>) -> Value {
    let inline = state.options.inline_think || matches!(state.options.profile, Profile::Generic);
    if inline {
        // The template opened <think>; an unfinished trace has no closing tag.
        let text = match content {
            Some(c) => format!("{reasoning}\n</think>\n\n{c}"),
            None => reasoning.to_string(),
        };
        return json!({"role": "assistant", "content": text});
    }
    let field = match state.options.profile {
        Profile::Vllm | Profile::Ollama => "reasoning",
        _ => "reasoning_content",
    };
    json!({"role": "assistant", "content": content, field: reasoning})
}

/// Prompt tokens of a request, counted the way a vLLM serving Qwen3-VL counts them, at the
/// worst a byte-level tokenizer can do: every byte of text one token, 5 per message for
/// ChatML's `<|im_start|>role\n … <|im_end|>\n`, 3 for the generation prompt, and per
/// image one token per 32×32 pixels (patch 16, merged 2×2) plus its two delimiters.
pub(super) fn prompt_tokens(v: &Value) -> u64 {
    let mut n = 3u64;
    for m in v.get("messages").and_then(Value::as_array).into_iter().flatten() {
        n += 5;
        match m.get("content") {
            Some(Value::String(t)) => n += t.len() as u64,
            Some(Value::Array(parts)) => {
                for p in parts {
                    if let Some(t) = p.get("text").and_then(Value::as_str) {
                        n += t.len() as u64;
                    }
                    let url = p.pointer("/image_url/url").and_then(Value::as_str).unwrap_or("");
                    if let Some((_, b64)) = url.split_once(";base64,") {
                        let dims = base64::engine::general_purpose::STANDARD
                            .decode(b64)
                            .ok()
                            .and_then(|b| image::load_from_memory(&b).ok())
                            .map(|i| (u64::from(i.width()), u64::from(i.height())));
                        let (w, h) = dims.unwrap_or((32, 32));
                        n += w.div_ceil(32) * h.div_ceil(32) + 2;
                    }
                }
            }
            _ => {}
        }
    }
    n
}

/// The question text and image of the first user message.
pub(super) fn parts(v: &Value) -> (String, Option<Vec<u8>>, bool) {
    let mut question = String::new();
    let mut image = None;
    let mut has_image = false;
    if let Some(content) = v.pointer("/messages/0/content").and_then(Value::as_array) {
        for p in content {
            match p.get("type").and_then(Value::as_str) {
                Some("text") => {
                    question = p.get("text").and_then(Value::as_str).unwrap_or_default().to_string()
                }
                Some("image_url") => {
                    has_image = true;
                    let url =
                        p.pointer("/image_url/url").and_then(Value::as_str).unwrap_or_default();
                    if let Some((_, b64)) = url.split_once(";base64,") {
                        image = base64::engine::general_purpose::STANDARD.decode(b64).ok();
                    }
                }
                _ => {}
            }
        }
    }
    (question, image, has_image)
}

pub(super) fn label_of(question: &str) -> Option<String> {
    let start =
        question.find("whether \"").map(|i| i + 9).or_else(|| question.find('"').map(|i| i + 1))?;
    let end = question[start..].find('"')? + start;
    Some(question[start..end].to_string())
}

/// Whether the request names the served model the way this server resolves names.
pub(super) fn model_ok(state: &State, model: &str) -> bool {
    let o = &state.options;
    match o.profile {
        Profile::Generic => model == state.model,
        Profile::Vllm => model == state.model || o.aliases.iter().any(|a| a == model),
        // Neither checks the name of a single served model.
        Profile::Sglang | Profile::Llamacpp => true,
        Profile::Ollama => {
            let tagged =
                if model.contains(':') { model.to_string() } else { format!("{model}:latest") };
            tagged == state.model || model == state.model
        }
    }
}
