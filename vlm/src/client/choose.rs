//! The class question (`verify.on_incorrect = "relabel"`): which of a few names the outlined
//! object is, the reply constrained to those names with the server's own mechanism.

use std::time::Instant;

use serde_json::Value;

use super::{Body, Client, message};
use crate::error::VlmError;
use crate::profile::ServerKind;
use crate::request::chat_body;
use crate::text::bound_text;

/// The answer to a class question.
#[derive(Debug, Clone, PartialEq)]
pub struct Choice {
    /// The option chosen; `None` when the request failed or the reply named none of them.
    pub chosen: Option<String>,
    /// The reply text, bounded like a verdict's.
    pub reply: String,
    /// Why it failed.
    pub error: Option<String>,
    /// HTTP attempts.
    pub attempts: u32,
    /// Wall time, ms.
    pub latency_ms: u64,
}

/// Reads the option out of a constrained reply: the bare name, or `{"class": name}`; only an
/// exact option counts.
pub fn read_choice(content: &str, options: &[String]) -> Option<String> {
    let text = crate::parse::answer_text(content)?.trim();
    let name = match serde_json::from_str::<Value>(text) {
        Ok(Value::Object(m)) => m.get("class").and_then(Value::as_str).map(str::to_string)?,
        Ok(Value::String(s)) => s,
        _ => text.trim_matches(|c: char| c == '"' || c == '.' || c.is_whitespace()).to_string(),
    };
    options.iter().find(|o| o.eq_ignore_ascii_case(&name)).cloned()
}

impl Client {
    /// Asks `question` about `image`, the answer constrained to one of `options` (greedy,
    /// thinking off where the server takes the switch). Never guesses: an answer that is not
    /// an option is `chosen: None`.
    pub async fn choose(
        &self,
        image: &[u8],
        mime: &str,
        question: &str,
        options: &[String],
    ) -> Result<Choice, VlmError> {
        self.in_flight.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let permit = self.sem.acquire().await;
        let started = Instant::now();
        let mut s = self.cfg.sampling.clone();
        (s.temperature, s.top_p, s.top_k, s.presence_penalty) = (0.0, 1.0, None, None);
        s.max_tokens = 64;
        let body = chat_body(&self.cfg.model, image, mime, question, &s);
        let per_server = |server: ServerKind| {
            let mut b = body.clone();
            server.apply_choice(options, &mut b);
            server.thinking_off(&mut b);
            b
        };
        let (mut attempts, mut endpoint) =
            (0, (String::new(), self.cfg.server.unwrap_or(ServerKind::Openai)));
        let sent = self.send(Body::PerServer(&per_server), &mut attempts, &mut endpoint).await;
        drop(permit);
        self.in_flight.fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
        let latency_ms = started.elapsed().as_millis() as u64;
        let keep = self.cfg.stored_reply_bytes;
        Ok(match sent? {
            Ok(v) => {
                let (content, _, _) = message(&v);
                let text = content.unwrap_or_default();
                Choice {
                    chosen: read_choice(&text, options),
                    reply: bound_text(&text, keep),
                    error: None,
                    attempts,
                    latency_ms,
                }
            }
            Err((status, why)) => Choice {
                chosen: None,
                reply: String::new(),
                error: Some(if status == 0 { why } else { format!("HTTP {status}: {why}") }),
                attempts,
                latency_ms,
            },
        })
    }
}

/// The class question's text: the candidates listed, and "none of these".
pub fn class_question(options: &[String]) -> String {
    let list: Vec<String> = options.iter().map(|o| format!("\"{o}\"")).collect();
    format!(
        "Look at the region outlined in RED in this indoor room photo.\n\nWhich of these is the object primarily enclosed by the outlined region: {}?\n\nAnswer with one of them exactly.",
        list.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_exact_option_is_a_choice() {
        let opts = vec!["chair".to_string(), "sofa".into(), "none of these".into()];
        assert_eq!(read_choice("sofa", &opts).as_deref(), Some("sofa"));
        assert_eq!(read_choice("{\"class\": \"Chair\"}", &opts).as_deref(), Some("chair"));
        assert_eq!(read_choice("\"none of these\"", &opts).as_deref(), Some("none of these"));
        assert_eq!(read_choice("<think>sofa?</think>chair.", &opts).as_deref(), Some("chair"));
        assert_eq!(read_choice("a sofa", &opts), None);
        assert_eq!(read_choice("{\"class\": \"bed\"}", &opts), None);
    }
}
