//! `curate-test-vlm`: the test VLM server as a process (for `make demo` and the benches).
//! Loopback only. Test equipment: the product never starts it.
//!
//! usage: curate-test-vlm [--port 18080] [--model curate-test-vlm] [--latency-ms 0] [--fault SPEC]...
//! SPEC: see `testkit::Rule::parse`, e.g. `429:every=3:retry_after=1`, `hang:label=door`.

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (mut port, mut model, mut latency, mut rules) =
        (18080u16, "curate-test-vlm".to_string(), 0u64, Vec::new());
    let mut i = 0;
    while i < args.len() {
        let v = args.get(i + 1).cloned().unwrap_or_default();
        match args[i].as_str() {
            "--port" => port = v.parse().unwrap_or(port),
            "--model" => model = v,
            "--latency-ms" => latency = v.parse().unwrap_or(0),
            "--fault" => match testkit::Rule::parse(&v) {
                Ok(r) => rules.push(r),
                Err(e) => {
                    eprintln!("{e}");
                    return std::process::ExitCode::from(1);
                }
            },
            other => {
                eprintln!("unknown argument {other}");
                return std::process::ExitCode::from(1);
            }
        }
        i += 2;
    }
    let server = match testkit::TestServer::start(port, &model) {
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
