//! `curate audit`: the static report, rendered in headless Chromium.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util::*;
use testkit::{Rule, TestServer};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn chromium() -> PathBuf {
    for c in ["chromium", "chromium-browser", "google-chrome"] {
        if let Ok(o) = Command::new("which").arg(c).output()
            && o.status.success()
        {
            return PathBuf::from(text(&o.stdout).trim());
        }
    }
    panic!("headless Chromium not found: install Debian's `chromium` package (`make test` does)");
}

fn headless(profile: &Path) -> Command {
    let mut c = Command::new(chromium());
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
    c
}

#[test]
fn the_report_renders_in_chromium_filters_and_never_runs_model_text() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    // Doors get a reply full of HTML that ends in "Incorrect": removed, so listed.
    srv.set_rules(vec![Rule::parse("html:label=door").unwrap()]);
    let t = tmp();
    let w = t.path().join("W");
    let cfg = root().join("configs/fixtures.toml");
    let url = format!("verify.base_url={}", srv.base_url());
    let o = curate_out(&[
        "run",
        "--input",
        s(&root().join("fixtures/synth")),
        "--out",
        s(&w),
        "--config",
        s(&cfg),
        "--filter",
        "synth/scene_0000/*",
        "--set",
        &url,
    ]);
    assert_eq!(code(&o), 0);
    let o = curate_out(&["audit", "--out", s(&w)]);
    assert_eq!(code(&o), 0);
    let page = w.join("audit/index.html");
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("&lt;script&gt;document.title=&#39;pwned&#39;&lt;/script&gt;"));
    let report: serde_json::Value =
        serde_json::from_slice(&curate_out(&["audit", "--out", s(&w), "--json"]).stdout).unwrap();
    let listed = report["entries"].as_array().unwrap().len();
    let doors =
        report["entries"].as_array().unwrap().iter().filter(|e| e["label"] == "door").count();
    assert!(doors >= 1 && listed > doors, "doors and the confused class are listed: {listed}");
    // Every listed image exists beside the page: the folder opens from disk.
    for e in report["entries"].as_array().unwrap() {
        for k in ["crop", "panorama"] {
            assert!(w.join("audit").join(e[k].as_str().unwrap()).exists(), "{k} of {e}");
        }
    }

    let profile = t.path().join("chrome");
    let dump = |fragment: &str| {
        let o = headless(&profile)
            .arg("--dump-dom")
            .arg(format!("file://{}{fragment}", page.display()))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o.stderr));
        text(&o.stdout)
    };
    let dom = dump("");
    assert!(dom.contains("data-ready=\"1\""), "the page's own script ran");
    assert!(!dom.contains("pwned=\"1\""), "no handler from the model's reply ran");
    assert!(
        dom.contains("<title>curate audit</title>"),
        "the reply's script did not change the title"
    );
    assert!(
        dom.contains("&lt;script&gt;document.title='pwned'&lt;/script&gt;"),
        "the reply shows as text"
    );
    assert_eq!(dom.matches("<script>").count(), 1);
    assert!(dom.contains(&format!("showing <span id=\"shown\">{listed}</span>")));
    // Filtering by class (from the URL fragment): only the doors stay visible.
    let dom = dump("#class=door");
    assert!(dom.contains(&format!("showing <span id=\"shown\">{doors}</span>")), "filtered count");
    let hidden = dom.matches("style=\"display: none;\"").count();
    assert_eq!(hidden, listed - doors);
    // A screenshot of the rendered page.
    let shot = t.path().join("audit.png");
    let o = headless(&profile)
        .arg("--window-size=1300,1400")
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", page.display()))
        .output()
        .unwrap();
    assert!(o.status.success());
    let img = image::open(&shot).unwrap().into_rgb8();
    assert_eq!(img.dimensions(), (1300, 1400));
    let nonwhite = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
    assert!(nonwhite > 50_000, "the page rendered content ({nonwhite} non-white pixels)");
    if let Some(dir) = std::env::var_os("CURATE_KEEP_CROPS") {
        std::fs::copy(&shot, PathBuf::from(dir).join("audit.png")).unwrap();
    }
}
