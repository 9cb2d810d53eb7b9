//! Verdicts inside JSON objects of a reply (`{"verdict": …}`, `{"answer": …}`, other keys).

use super::tokens::*;

/// JSON objects in the text: their byte spans and the verdict they carry, if any.
pub(super) fn json_verdicts(text: &str) -> Vec<(usize, usize, Option<bool>)> {
    let bytes = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] != b'{' {
            i += 1;
            continue;
        }
        // The matching brace, ignoring braces inside strings.
        let (mut depth, mut in_str, mut esc, mut end) = (0i32, false, false, None);
        for (k, &b) in bytes.iter().enumerate().skip(i) {
            if in_str {
                match (esc, b) {
                    (true, _) => esc = false,
                    (false, b'\\') => esc = true,
                    (false, b'"') => in_str = false,
                    _ => {}
                }
                continue;
            }
            match b {
                b'"' => in_str = true,
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = Some(k + 1);
                        break;
                    }
                }
                _ => {}
            }
        }
        let Some(end) = end else { break };
        match serde_json::from_str::<serde_json::Value>(&text[i..end]) {
            Ok(serde_json::Value::Object(map)) => {
                out.push((i, end, json_verdict(&map)));
                i = end;
            }
            _ => i += 1,
        }
    }
    out
}

/// Keys whose value is free text about the image, never the verdict.
pub(super) fn free_text_key(k: &str) -> bool {
    matches!(
        k,
        "reasoning"
            | "reason"
            | "explanation"
            | "why"
            | "analysis"
            | "thought"
            | "thoughts"
            | "thinking"
            | "object"
            | "label"
            | "description"
            | "notes"
            | "note"
            | "comment"
            | "region"
            | "step1"
            | "step2"
    )
}

/// The verdict of one JSON object: `{"verdict": "Correct"}` and the forms a model writes
/// instead: any key but free text whose value is only a verdict word (`{"status":
/// "Incorrect"}`), a yes/no or boolean under a key that names the label's fitness
/// (`{"label_is_correct": true}`, `{"reasonable": "no"}`). Keys that disagree decide
/// nothing.
pub(super) fn json_verdict(map: &serde_json::Map<String, serde_json::Value>) -> Option<bool> {
    let mut seen: Option<bool> = None;
    let mut conflict = false;
    for (key, value) in map {
        let k = key.to_lowercase();
        if free_text_key(&k) {
            continue;
        }
        // `incorrect` holds `correct`: the negative names first.
        let negative_key =
            ["incorrect", "wrong", "mismatch", "invalid"].iter().any(|n| k.contains(n));
        let fitness_key = negative_key
            || ["correct", "reasonable", "valid", "match", "fits", "accurate", "appropriate", "ok"]
                .iter()
                .any(|n| k.contains(n));
        let v = match value {
            serde_json::Value::String(s) => {
                let s: String = s.chars().filter(|c| c.is_alphanumeric() || *c == ' ').collect();
                let s = normalize(s.trim());
                let toks = tokenize(&s);
                match toks.as_slice() {
                    [t] if verdict_word(t.tok).is_some() => verdict_word(t.tok),
                    [n, t] if n.tok == Tok::Word("not") => verdict_word(t.tok).map(|c| !c),
                    [t] if fitness_key => yes_no(t.tok)
                        .or(match t.tok {
                            Tok::Word("true") => Some(true),
                            Tok::Word("false") => Some(false),
                            _ => None,
                        })
                        .map(|y| y != negative_key),
                    _ => None,
                }
            }
            serde_json::Value::Bool(b) if fitness_key => Some(*b != negative_key),
            _ => None,
        };
        if let Some(v) = v {
            conflict |= seen.is_some_and(|s| s != v);
            seen = Some(v);
        }
    }
    if conflict { None } else { seen }
}
