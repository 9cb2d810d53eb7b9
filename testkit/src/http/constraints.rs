//! Which constraint a request carries, read the way each server reads it (choice, regex,
//! JSON schema, thinking off), and the error model.

use super::*;

/// The follow-up constraint this server honours, if the request carries it: `Some(true)` for
/// a JSON schema (answer `{"verdict": …}`), `Some(false)` for a choice or regex (answer the
/// word). Everything else is dropped, as the real server drops it.
pub(super) fn honoured_constraint(p: Profile, v: &Value) -> Option<bool> {
    let rf_schema = v.pointer("/response_format/type").and_then(Value::as_str)
        == Some("json_schema")
        && v.pointer("/response_format/json_schema/schema").is_some_and(Value::is_object);
    match p {
        Profile::Vllm => {
            if v.pointer("/structured_outputs/choice").is_some_and(Value::is_array) {
                Some(false)
            } else {
                rf_schema.then_some(true)
            }
        }
        Profile::Sglang => {
            if v.get("regex").is_some_and(Value::is_string) {
                Some(false)
            } else {
                rf_schema.then_some(true)
            }
        }
        Profile::Llamacpp => {
            (rf_schema || v.get("json_schema").is_some_and(Value::is_object)).then_some(true)
        }
        Profile::Ollama | Profile::Generic => rf_schema.then_some(true),
    }
}

/// Whether the first request carries the answer schema (`reasoning` string with a
/// `maxLength`, `answer` enum exactly Correct/Incorrect) where this server reads it: vLLM
/// `structured_outputs.json` or `response_format`, llama-server top-level `json_schema` or
/// `response_format`, SGLang `response_format` with a `name`, Ollama and a generic server
/// `response_format`. A schema elsewhere is dropped, as the real server drops it.
pub(super) fn honoured_schema(p: Profile, v: &Value) -> bool {
    let rf = (v.pointer("/response_format/type").and_then(Value::as_str) == Some("json_schema"))
        .then(|| v.pointer("/response_format/json_schema/schema"))
        .flatten();
    let named = v.pointer("/response_format/json_schema/name").is_some_and(Value::is_string);
    let schema = match p {
        Profile::Vllm => v.pointer("/structured_outputs/json").or(rf),
        Profile::Llamacpp => v.get("json_schema").or(rf),
        Profile::Sglang => rf.filter(|_| named),
        Profile::Ollama | Profile::Generic => rf,
    };
    schema.is_some_and(|s| {
        s.pointer("/properties/answer/enum") == Some(&json!(["Correct", "Incorrect"]))
            && s.pointer("/properties/reasoning/type") == Some(&json!("string"))
            && s.pointer("/properties/reasoning/maxLength").is_some_and(Value::is_u64)
    })
}

/// The options a class question's reply is constrained to, where this server reads the
/// constraint: vLLM `structured_outputs.choice`, SGLang `regex` (a plain alternation),
/// else a `response_format` schema with a `class` enum. `Some((options, json))`.
pub(super) fn class_constraint(p: Profile, v: &Value) -> Option<(Vec<String>, bool)> {
    let strings = |a: &Value| -> Option<Vec<String>> {
        a.as_array().map(|a| a.iter().filter_map(Value::as_str).map(str::to_string).collect())
    };
    let rf_enum = (v.pointer("/response_format/type").and_then(Value::as_str)
        == Some("json_schema"))
    .then(|| v.pointer("/response_format/json_schema/schema/properties/class/enum"))
    .flatten()
    .and_then(strings)
    .map(|o| (o, true));
    match p {
        Profile::Vllm => v
            .pointer("/structured_outputs/choice")
            .and_then(strings)
            .map(|o| (o, false))
            .or(rf_enum),
        Profile::Sglang => {
            let re = v.get("regex").and_then(Value::as_str)?;
            let inner = re.strip_prefix('(')?.strip_suffix(')')?;
            let opts = inner.split('|').map(|o| o.replace('\\', "")).collect();
            Some((opts, false))
        }
        Profile::Llamacpp | Profile::Ollama | Profile::Generic => rf_enum,
    }
}

/// The options a class question lists (the quoted names after "Which of these").
pub(super) fn listed_options(question: &str) -> Option<Vec<String>> {
    let rest = &question[question.find("Which of these")?..];
    let line = rest.lines().next()?;
    Some(line.split('"').skip(1).step_by(2).map(str::to_string).collect())
}

/// The error model: whether the judge errs on this question (a seeded hash of the image
/// and the question against `error_rate`).
pub(super) fn errs(state: &State, image: &[u8], question: &str, salt: &str) -> bool {
    crate::errs(state.options.error_rate, state.options.error_seed, image, question, salt)
}

/// Whether the request turns thinking off the way this server takes it.
pub(super) fn thinking_off(p: Profile, v: &Value) -> bool {
    let effort_none = v.get("reasoning_effort").and_then(Value::as_str) == Some("none")
        || v.pointer("/reasoning/effort").and_then(Value::as_str) == Some("none");
    let kwarg = v.pointer("/chat_template_kwargs/enable_thinking") == Some(&json!(false));
    match p {
        Profile::Vllm | Profile::Sglang | Profile::Llamacpp => kwarg || effort_none,
        Profile::Ollama => effort_none,
        Profile::Generic => false,
    }
}
