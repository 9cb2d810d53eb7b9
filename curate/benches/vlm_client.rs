//! The verifier client against the test VLM server answering after a fixed delay: requests
//! per second at concurrency 32 and 128 next to the ideal `concurrency / delay`, and the
//! client's CPU time per request (crop with outline, JPEG encoding, request body, parsing).
//!
//! The server runs in this process in echo mode (a fixed reply, no judging), so what is
//! measured is the client, not the test server's judge.

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use curate::api::BitMask;
use curate::api::render_crop;
use projection::Rgb8;
use std::hint::black_box;
use testkit::TestServer;
use vlm::{Client, ClientConfig, Sampling};

const DELAY_MS: u64 = 200;

fn client(url: String, concurrency: usize) -> Client {
    Client::new(ClientConfig {
        base_urls: vec![url],
        model: "curate-test-vlm".into(),
        api_key: None,
        concurrency,
        timeout: Duration::from_secs(30),
        connect_timeout: Duration::from_secs(5),
        retries: 0,
        backoff_base: Duration::from_millis(50),
        backoff_max: Duration::from_millis(200),
        breaker_threshold: 1000,
        breaker_wait: Duration::from_secs(1),
        endpoint_cooldown: Duration::from_secs(30),
        sampling: Sampling::greedy(0.0, 1.0, 64, 0),
        ..ClientConfig::new(Vec::new(), "")
    })
    .unwrap_or_else(|e| panic!("{e}"))
}

fn scene() -> (Rgb8, BitMask) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/synth/scene_0000/pano_00/rgb.jpg");
    let img = image::open(path).map(|i| i.into_rgb8()).unwrap_or_else(|e| panic!("{e}"));
    let erp =
        Rgb8::from_raw(img.width(), img.height(), img.into_raw()).unwrap_or_else(|e| panic!("{e}"));
    let mut m = BitMask::new(1024, 512);
    for y in 200..330 {
        m.set_run(y, 420, 560);
    }
    (erp, m)
}

fn bench(c: &mut Criterion) {
    let server = TestServer::start(0, "curate-test-vlm").unwrap_or_else(|e| panic!("{e}"));
    server.set_fixed_reply(Some("1. A chair.\n2. \"chair\" fits.\n3. Correct".into()));
    server.set_latency_ms(DELAY_MS);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap_or_else(|e| panic!("{e}"));
    let (erp, mask) = scene();
    let crop = render_crop(&erp, &mask, 0.25, 512);
    let jpeg = curate::api::jpeg_rgb("crop", &crop, 92).unwrap_or_else(|e| panic!("{e}"));
    let question = vlm::PAPER_PROMPT.replace("{lbl}", "chair");

    let mut g = c.benchmark_group("vlm_throughput");
    g.sample_size(10);
    for concurrency in [32usize, 128] {
        let cl = std::sync::Arc::new(client(server.base_url(), concurrency));
        let requests = concurrency * 4;
        let ideal = concurrency as f64 / (DELAY_MS as f64 / 1000.0);
        let mut rates = Vec::new();
        g.bench_function(format!("concurrency_{concurrency}_x{requests}_requests"), |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let started = Instant::now();
                    rt.block_on(async {
                        let mut set = tokio::task::JoinSet::new();
                        for _ in 0..requests {
                            let (cl, img, q) = (cl.clone(), jpeg.clone(), question.clone());
                            set.spawn(async move {
                                cl.verify(&img, "image/jpeg", &q).await.map(|o| o.verdict)
                            });
                        }
                        while let Some(r) = set.join_next().await {
                            let _ = black_box(r);
                        }
                    });
                    let el = started.elapsed();
                    rates.push(requests as f64 / el.as_secs_f64());
                    total += el;
                }
                total
            })
        });
        rates.sort_by(f64::total_cmp);
        let Some(&median) = rates.get(rates.len() / 2) else { continue };
        eprintln!(
            "concurrency {concurrency}: {median:.1} requests/s, ideal {ideal:.1} ({:.1}% of ideal), {DELAY_MS} ms per answer",
            100.0 * median / ideal
        );
    }
    g.finish();

    // Client CPU per request: what the stage does besides waiting.
    let mut g = c.benchmark_group("vlm_client_cpu_per_request");
    g.bench_function("render_crop_with_outline", |b| {
        b.iter(|| black_box(render_crop(&erp, &mask, 0.25, 512)))
    });
    g.bench_function("encode_jpeg_q92", |b| {
        b.iter(|| black_box(curate::api::jpeg_rgb("crop", &crop, 92).map(|v| v.len())))
    });
    let s = Sampling::greedy(0.0, 1.0, 512, 0);
    g.bench_function("request_body_base64", |b| {
        b.iter(|| {
            black_box(
                serde_json::to_vec(&vlm::chat_body("m", &jpeg, "image/jpeg", &question, &s))
                    .map(|v| v.len()),
            )
        })
    });
    let reply = "1. The outlined region mostly encloses a chair.\n2. \"chair\" is a reasonable semantic label for it.\n3. Correct";
    g.bench_function("parse_verdict", |b| b.iter(|| black_box(vlm::parse_verdict(Some(reply)))));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
