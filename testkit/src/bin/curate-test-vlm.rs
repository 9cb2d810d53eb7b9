//! `curate-test-vlm`: the test VLM server as a process (for `make demo` and the benches).
//! Loopback only. Test equipment: the product never starts it.
//!
//! usage: curate-test-vlm [--port 18080] [--model curate-test-vlm] [--latency-ms 0]
//!   [--profile generic|vllm|sglang|llamacpp|ollama] [--style instruct|thinking]
//!   [--inline-think] [--ignores-thinking-off] [--no-vision] [--loading-ms N]
//!   [--alias NAME]... [--max-queue N] [--max-model-len N]
//!   [--error-rate P] [--error-rate-right P] [--error-rate-wrong P] [--error-seed S]
//!   [--fault SPEC]...
//! SPEC: see `testkit::Rule::parse`, e.g. `429:every=3:retry_after=1`, `hang:label=door`.

use testkit::{Profile, ServerOptions, Style};

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (mut port, mut model, mut latency, mut rules) =
        (18080u16, "curate-test-vlm".to_string(), 0u64, Vec::new());
    let mut o = ServerOptions::default();
    let mut i = 0;
    let fail = |e: String| {
        eprintln!("{e}");
        std::process::ExitCode::from(1)
    };
    while i < args.len() {
        let v = args.get(i + 1).cloned().unwrap_or_default();
        let mut takes_value = true;
        match args[i].as_str() {
            "--port" => port = v.parse().unwrap_or(port),
            "--model" => model = v,
            "--latency-ms" => latency = v.parse().unwrap_or(0),
            "--profile" => match Profile::parse(&v) {
                Ok(p) => o.profile = p,
                Err(e) => return fail(e),
            },
            "--style" => match v.as_str() {
                "instruct" => o.style = Style::Instruct,
                "thinking" => o.style = Style::Thinking,
                s => return fail(format!("unknown style `{s}` (instruct, thinking)")),
            },
            "--loading-ms" => o.loading_ms = v.parse().unwrap_or(0),
            "--alias" => o.aliases.push(v),
            "--max-queue" => o.max_queue = v.parse().unwrap_or(512),
            "--max-model-len" => match v.parse() {
                Ok(n) => o.max_model_len = n,
                Err(_) => return fail(format!("bad --max-model-len `{v}`")),
            },
            "--error-rate" => match v.parse::<f64>() {
                Ok(p) if (0.0..=1.0).contains(&p) => o.error_rate = p,
                _ => return fail(format!("--error-rate {v}: a share between 0 and 1")),
            },
            "--error-rate-right" | "--error-rate-wrong" => match v.parse::<f64>() {
                Ok(p) if (0.0..=1.0).contains(&p) => {
                    if args[i] == "--error-rate-right" {
                        o.error_rate_right = Some(p);
                    } else {
                        o.error_rate_wrong = Some(p);
                    }
                }
                _ => return fail(format!("{} {v}: a share between 0 and 1", args[i])),
            },
            "--error-seed" => match v.parse() {
                Ok(s) => o.error_seed = s,
                Err(_) => return fail(format!("--error-seed {v}: an integer")),
            },
            "--inline-think" => (o.inline_think, takes_value) = (true, false),
            "--ignores-thinking-off" => (o.ignores_thinking_off, takes_value) = (true, false),
            "--no-vision" => (o.no_vision, takes_value) = (true, false),
            "--fault" => match testkit::Rule::parse(&v) {
                Ok(r) => rules.push(r),
                Err(e) => return fail(e),
            },
            other => return fail(format!("unknown argument {other}")),
        }
        i += if takes_value { 2 } else { 1 };
    }
    let server = match testkit::TestServer::start_with(port, &model, o) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("cannot listen on 127.0.0.1:{port}: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    server.set_latency_ms(latency);
    server.set_rules(rules);
    eprintln!("curate-test-vlm serving `{model}` at {}", server.base_url());
    loop {
        std::thread::sleep(std::time::Duration::from_secs(3600));
    }
}
