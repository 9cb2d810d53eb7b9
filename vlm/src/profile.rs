//! Server profiles: what vLLM, SGLang, llama-server, Ollama and a generic OpenAI-compatible
//! server honour, list and answer (summary: `docs/verify.md`, "Serving Qwen3-VL"; sources:
//! `docs/vlm-servers.md`).
//!
//! Servers drop request fields they do not know without an error, so the follow-up's
//! constraint and the switch that turns thinking off must be the server's own; the profile
//! is detected from `GET /models` (`owned_by`, Ollama's `/api/version`) or set in the config.

use serde_json::{Value, json};

/// Which server answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ServerKind {
    /// vLLM (`owned_by: "vllm"`): `structured_outputs.choice`, reasoning in `reasoning`.
    Vllm,
    /// SGLang (`owned_by: "sglang"`): top-level `regex`, reasoning in `reasoning_content`.
    Sglang,
    /// llama.cpp's llama-server (`owned_by: "llamacpp"`): `response_format` JSON schema,
    /// model aliases, 503 "Loading model" while starting.
    Llamacpp,
    /// Ollama's `/v1` (`/api/version` answers): `response_format` JSON schema, `name:tag` ids,
    /// thinking switched off with `reasoning_effort: "none"`.
    Ollama,
    /// Any other OpenAI-compatible server: `response_format` JSON schema only.
    Openai,
}

/// How the follow-up constrains the answer to the two words.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Constraint {
    /// vLLM's `structured_outputs: {"choice": [...]}`.
    Choice,
    /// SGLang's top-level `regex`.
    Regex,
    /// OpenAI `response_format` with a nested `json_schema.schema` (the form every server
    /// reads; llama-server builds before mid-2026 ignore a flat `schema`).
    JsonSchema,
}

impl ServerKind {
    /// Every kind, for parsing and listing.
    pub const ALL: [ServerKind; 5] = [
        ServerKind::Vllm,
        ServerKind::Sglang,
        ServerKind::Llamacpp,
        ServerKind::Ollama,
        ServerKind::Openai,
    ];

    /// The config name (`verify.server`).
    pub fn name(self) -> &'static str {
        match self {
            ServerKind::Vllm => "vllm",
            ServerKind::Sglang => "sglang",
            ServerKind::Llamacpp => "llamacpp",
            ServerKind::Ollama => "ollama",
            ServerKind::Openai => "openai",
        }
    }

    /// Parses a config name; `"auto"` is `Ok(None)`.
    pub fn parse(name: &str) -> Result<Option<ServerKind>, String> {
        if name == "auto" {
            return Ok(None);
        }
        ServerKind::ALL.into_iter().find(|k| k.name() == name).map(Some).ok_or_else(|| {
            format!("unknown server `{name}`: use auto, vllm, sglang, llamacpp, ollama or openai")
        })
    }

    /// The kind a `/models` entry's `owned_by` names (Ollama's is the model's namespace, so it
    /// is recognised by `/api/version` instead).
    pub fn from_owned_by(owned_by: &str) -> Option<ServerKind> {
        match owned_by {
            "vllm" => Some(ServerKind::Vllm),
            "sglang" => Some(ServerKind::Sglang),
            "llamacpp" => Some(ServerKind::Llamacpp),
            _ => None,
        }
    }

    /// The follow-up's constraint.
    pub fn constraint(self) -> Constraint {
        match self {
            ServerKind::Vllm => Constraint::Choice,
            ServerKind::Sglang => Constraint::Regex,
            ServerKind::Llamacpp | ServerKind::Ollama | ServerKind::Openai => {
                Constraint::JsonSchema
            }
        }
    }

    /// Adds the fields that turn thinking off where the server takes them (a generic server
    /// gets none: an unknown value could be refused).
    pub fn thinking_off(self, body: &mut Value) {
        match self {
            ServerKind::Vllm | ServerKind::Sglang | ServerKind::Llamacpp => {
                body["chat_template_kwargs"] = json!({"enable_thinking": false});
            }
            ServerKind::Ollama => body["reasoning_effort"] = json!("none"),
            ServerKind::Openai => {}
        }
    }

    /// The base URL of the server's native API (Ollama's `/api/version`): `base_url` without a
    /// trailing `/v1`.
    pub fn native_root(base_url: &str) -> &str {
        let u = base_url.trim_end_matches('/');
        u.strip_suffix("/v1").unwrap_or(u)
    }
}

/// Longest `reasoning` a schema answer may hold, in characters: room for the paper's three
/// steps inside a 512-token reply, so the answer is never cut off.
pub const REASONING_MAX_CHARS: u32 = 1200;

/// The JSON schema of a schema answer (`verify.answer = "schema"`): the chain of thought
/// first, bounded, then the verdict, one of two words.
pub fn answer_schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "reasoning": {"type": "string", "maxLength": REASONING_MAX_CHARS},
            "answer": {"type": "string", "enum": ["Correct", "Incorrect"]},
        },
        "required": ["reasoning", "answer"],
        "additionalProperties": false,
    })
}

/// The JSON schema of a class answer: `{"class": one of options}`.
pub fn class_schema(options: &[String]) -> Value {
    json!({
        "type": "object",
        "properties": {"class": {"type": "string", "enum": options}},
        "required": ["class"],
        "additionalProperties": false,
    })
}

/// A regex that matches exactly one of `options` (SGLang's `regex`).
pub fn alternatives_regex(options: &[String]) -> String {
    let escaped: Vec<String> =
        options
            .iter()
            .map(|o| {
                o.chars()
                    .map(|c| {
                        if c.is_alphanumeric() || c == ' ' {
                            c.to_string()
                        } else {
                            format!("\\{c}")
                        }
                    })
                    .collect()
            })
            .collect();
    format!("({})", escaped.join("|"))
}

fn response_format(name: &str, schema: Value) -> Value {
    json!({"type": "json_schema", "json_schema": {"name": name, "schema": schema}})
}

impl ServerKind {
    /// Makes the request's answer follow [`answer_schema`] with this server's own mechanism:
    /// vLLM `structured_outputs.json` (`StructuredOutputsParams.json`), llama-server's
    /// top-level `json_schema`, and `response_format` with a nested, named `json_schema`
    /// for SGLang, Ollama (turned into its native `format`) and a generic server.
    pub fn apply_answer_schema(self, body: &mut Value) {
        let schema = answer_schema();
        match self {
            ServerKind::Vllm => body["structured_outputs"] = json!({"json": schema}),
            ServerKind::Llamacpp => body["json_schema"] = schema,
            ServerKind::Sglang | ServerKind::Ollama | ServerKind::Openai => {
                body["response_format"] = response_format("verdict_answer", schema);
            }
        }
    }

    /// Constrains the reply to one of `options` with this server's own mechanism: vLLM
    /// `structured_outputs.choice`, SGLang's `regex`, else a JSON schema `{"class": …}`.
    pub fn apply_choice(self, options: &[String], body: &mut Value) {
        match self {
            ServerKind::Vllm => body["structured_outputs"] = json!({"choice": options}),
            ServerKind::Sglang => body["regex"] = json!(alternatives_regex(options)),
            ServerKind::Llamacpp | ServerKind::Ollama | ServerKind::Openai => {
                body["response_format"] = response_format("class", class_schema(options));
            }
        }
    }
}

impl std::fmt::Display for ServerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Constraint {
    /// Adds the constraint to a request body.
    pub fn apply(self, body: &mut Value) {
        match self {
            Constraint::Choice => {
                body["structured_outputs"] = json!({"choice": ["Correct", "Incorrect"]});
            }
            Constraint::Regex => body["regex"] = json!("(Correct|Incorrect)"),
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
    }
}

/// What `GET /models` lists.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Listing {
    /// `data[].id` (or `models[].name`).
    pub ids: Vec<String>,
    /// llama-server's `data[].aliases`.
    pub aliases: Vec<String>,
    /// vLLM's and SGLang's `data[].root` (the model path behind a served name).
    pub roots: Vec<String>,
    /// The first `owned_by`.
    pub owned_by: Option<String>,
    /// llama-server's `architecture.input_modalities`, when listed.
    pub input_modalities: Option<Vec<String>>,
    /// vLLM's and SGLang's `data[].max_model_len`: the context in tokens, prompt and
    /// completion together (the smallest listed).
    pub max_model_len: Option<u64>,
}

impl Listing {
    /// Reads a `/models` body leniently.
    pub fn parse(v: &Value) -> Listing {
        let mut l = Listing::default();
        let entries = v.get("data").or_else(|| v.get("models")).and_then(Value::as_array);
        for m in entries.into_iter().flatten() {
            if let Some(id) =
                ["id", "name", "model"].iter().find_map(|k| m.get(*k).and_then(Value::as_str))
            {
                l.ids.push(id.to_string());
            }
            let strings = |k: &str| -> Vec<String> {
                m.get(k)
                    .and_then(Value::as_array)
                    .map(|a| a.iter().filter_map(Value::as_str).map(str::to_string).collect())
                    .unwrap_or_default()
            };
            l.aliases.extend(strings("aliases"));
            if let Some(r) = m.get("root").and_then(Value::as_str) {
                l.roots.push(r.to_string());
            }
            if let Some(n) = m.get("max_model_len").and_then(Value::as_u64) {
                l.max_model_len = Some(l.max_model_len.map_or(n, |k| k.min(n)));
            }
            if l.owned_by.is_none() {
                l.owned_by = m.get("owned_by").and_then(Value::as_str).map(str::to_string);
            }
            if let Some(mods) =
                m.pointer("/architecture/input_modalities").and_then(Value::as_array)
            {
                l.input_modalities =
                    Some(mods.iter().filter_map(Value::as_str).map(str::to_string).collect());
            }
        }
        l
    }

    /// The listed name that serves `model` on this kind of server, if any: vLLM, SGLang and a
    /// generic server by exact id; llama-server by id, alias or the id's file name; Ollama by
    /// `name:tag`, a name without a tag meaning `:latest`.
    pub fn serves(&self, kind: ServerKind, model: &str) -> Option<String> {
        let exact = self.ids.iter().find(|id| *id == model);
        match kind {
            ServerKind::Vllm | ServerKind::Sglang | ServerKind::Openai => exact.cloned(),
            ServerKind::Llamacpp => exact
                .or_else(|| self.aliases.iter().find(|a| *a == model))
                .or_else(|| self.ids.iter().find(|id| id.rsplit(['/', '\\']).next() == Some(model)))
                .cloned(),
            ServerKind::Ollama => {
                let tagged =
                    if model.contains(':') { model.to_string() } else { format!("{model}:latest") };
                self.ids.iter().find(|id| **id == tagged || *id == model).cloned()
            }
        }
    }

    /// Every name a request could use, for messages.
    pub fn names(&self) -> String {
        let mut all: Vec<&str> = self.ids.iter().chain(&self.aliases).map(String::as_str).collect();
        all.dedup();
        if all.is_empty() { "nothing".into() } else { all.join(", ") }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_server_gets_its_own_constraint_and_thinking_switch() {
        let mut b = json!({});
        ServerKind::Vllm.constraint().apply(&mut b);
        ServerKind::Vllm.thinking_off(&mut b);
        assert_eq!(b["structured_outputs"]["choice"], json!(["Correct", "Incorrect"]));
        assert_eq!(b["chat_template_kwargs"]["enable_thinking"], json!(false));
        let mut b = json!({});
        ServerKind::Sglang.constraint().apply(&mut b);
        assert_eq!(b["regex"], json!("(Correct|Incorrect)"));
        for k in [ServerKind::Llamacpp, ServerKind::Ollama, ServerKind::Openai] {
            let mut b = json!({});
            k.constraint().apply(&mut b);
            assert!(
                b["response_format"]["json_schema"]["schema"]["properties"]["verdict"].is_object()
            );
            assert!(b.get("structured_outputs").is_none());
        }
        let mut b = json!({});
        ServerKind::Ollama.thinking_off(&mut b);
        assert_eq!(b["reasoning_effort"], json!("none"));
        assert!(b.get("chat_template_kwargs").is_none());
        let mut b = json!({});
        ServerKind::Openai.thinking_off(&mut b);
        assert_eq!(b, json!({}));
    }

    #[test]
    fn each_server_gets_the_answer_schema_and_the_class_choice_its_own_way() {
        let enum_of = |s: &Value| s["properties"]["answer"]["enum"].clone();
        let mut b = json!({});
        ServerKind::Vllm.apply_answer_schema(&mut b);
        assert_eq!(enum_of(&b["structured_outputs"]["json"]), json!(["Correct", "Incorrect"]));
        assert!(b.get("response_format").is_none());
        let mut b = json!({});
        ServerKind::Llamacpp.apply_answer_schema(&mut b);
        assert_eq!(b["json_schema"]["properties"]["reasoning"]["maxLength"], REASONING_MAX_CHARS);
        for k in [ServerKind::Sglang, ServerKind::Ollama, ServerKind::Openai] {
            let mut b = json!({});
            k.apply_answer_schema(&mut b);
            assert_eq!(b["response_format"]["json_schema"]["name"], "verdict_answer");
            assert_eq!(
                enum_of(&b["response_format"]["json_schema"]["schema"]),
                json!(["Correct", "Incorrect"])
            );
        }
        let opts = vec!["chair".to_string(), "tv (screen)".into(), "none of these".into()];
        let mut b = json!({});
        ServerKind::Vllm.apply_choice(&opts, &mut b);
        assert_eq!(b["structured_outputs"]["choice"], json!(opts));
        let mut b = json!({});
        ServerKind::Sglang.apply_choice(&opts, &mut b);
        assert_eq!(b["regex"], json!("(chair|tv \\(screen\\)|none of these)"));
        let mut b = json!({});
        ServerKind::Ollama.apply_choice(&opts, &mut b);
        assert_eq!(
            b["response_format"]["json_schema"]["schema"]["properties"]["class"]["enum"],
            json!(opts)
        );
    }

    #[test]
    fn model_names_match_the_way_each_server_resolves_them() {
        let llama =
            Listing::parse(&json!({"data": [{"id": "/models/Qwen3VL-8B-Instruct-Q4_K_M.gguf",
            "aliases": ["qwen3-vl", "qwen"], "owned_by": "llamacpp"}]}));
        assert_eq!(llama.owned_by.as_deref(), Some("llamacpp"));
        for m in ["qwen3-vl", "qwen", "Qwen3VL-8B-Instruct-Q4_K_M.gguf"] {
            assert!(llama.serves(ServerKind::Llamacpp, m).is_some(), "{m}");
        }
        assert!(llama.serves(ServerKind::Llamacpp, "llava").is_none());
        let ollama = Listing::parse(&json!({"object": "list", "data": [
            {"id": "qwen3-vl:latest", "owned_by": "library"},
            {"id": "qwen3-vl:8b-instruct", "owned_by": "library"}]}));
        assert_eq!(
            ollama.serves(ServerKind::Ollama, "qwen3-vl").as_deref(),
            Some("qwen3-vl:latest")
        );
        assert!(ollama.serves(ServerKind::Ollama, "qwen3-vl:8b-instruct").is_some());
        assert!(ollama.serves(ServerKind::Ollama, "qwen3-vl:8b").is_none());
        let vllm = Listing::parse(
            &json!({"data": [{"id": "qwen", "root": "Qwen/Qwen3-VL-8B-Instruct", "owned_by": "vllm"}]}),
        );
        assert!(vllm.serves(ServerKind::Vllm, "qwen").is_some());
        assert_eq!(vllm.max_model_len, None);
        let sized = Listing::parse(&json!({"data": [{"id": "q", "max_model_len": 4096}]}));
        assert_eq!(sized.max_model_len, Some(4096));
        assert!(
            vllm.serves(ServerKind::Vllm, "Qwen/Qwen3-VL-8B-Instruct").is_none(),
            "vLLM checks the served name"
        );
        assert_eq!(ServerKind::parse("auto"), Ok(None));
        assert_eq!(ServerKind::parse("llamacpp"), Ok(Some(ServerKind::Llamacpp)));
        assert!(ServerKind::parse("tgi").is_err());
        assert_eq!(ServerKind::native_root("http://h:11434/v1/"), "http://h:11434");
    }
}
