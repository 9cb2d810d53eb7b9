//! `curate audit` and `curate review apply`: the static report driven in a real browser
//! (Selenium WebDriver, Debian's chromium and chromium-driver), model text that stays text
//! on every page type, and a curator's decisions changing exactly the masks they name.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::util::*;
use testkit::{Rule, TestServer};

/// A finished work directory over every fixture panorama with the verifier on; doors get a
/// reply full of HTML that ends in "Incorrect".
fn verified_run(t: &Path, srv: &TestServer) -> PathBuf {
    srv.set_rules(vec![Rule::parse("html:label=door").unwrap()]);
    let w = t.join("W");
    Curate::fixtures_run(&fixture("synth"), &w).vlm(&srv.base_url()).expect(0);
    w
}

fn audit(w: &Path) -> Out {
    Curate::new("audit")
        .out(w)
        .args(["--gt", fixture("synth").to_str().unwrap(), "--dataset", "synth"])
        .set("audit.page_size=5")
        .expect(0)
}

#[test]
fn every_page_type_shows_model_text_as_text_and_lists_what_it_says() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let w = verified_run(t.path(), &srv);
    let o = audit(&w);
    assert!(o.stderr().contains("panorama pages"), "{}", o.stderr());
    let report = Curate::new("audit")
        .out(&w)
        .args(["--gt", fixture("synth").to_str().unwrap(), "--dataset", "synth", "--json"])
        .expect(0)
        .json();
    let lists = &report["lists"];
    let removed = lists["removed"].as_array().unwrap();
    assert!(removed.iter().any(|m| m["label"] == "door"), "the HTML-reply doors are removed");
    assert!(!lists["kept"].as_array().unwrap().is_empty());
    assert!(!lists["unlabelled"].as_array().unwrap().is_empty());
    assert_eq!(report["removed"].as_u64().unwrap() as usize, removed.len());
    // Every page type is on disk, every image a page names exists, and the reply's markup
    // is escaped in each.
    let root = w.join("audit");
    let door = removed.iter().find(|m| m["label"] == "door").unwrap();
    let door_item = door["item"].as_str().unwrap().replace('/', "__");
    let pages = [
        root.join("index.html"),
        root.join("lists/removed/_all/1.html"),
        root.join("lists/removed/door/1.html"),
        root.join(format!("pano/{door_item}.html")),
    ];
    for p in &pages {
        let html = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(html.matches("<script").count(), 1, "{}: only the report's script", p.display());
        assert!(!html.contains("<script>document.title"), "{}", p.display());
        assert!(!html.contains("<img src=x"), "{}", p.display());
        for src in html.split("src=\"").skip(1).map(|s| s.split('"').next().unwrap()) {
            if src.starts_with("file://") {
                continue;
            }
            let target = p.parent().unwrap().join(src.replace("%20", " "));
            assert!(target.exists(), "{}: {src} is missing", p.display());
        }
    }
    let list_page = std::fs::read_to_string(&pages[1]).unwrap();
    assert!(list_page.contains("&lt;script&gt;document.title=&#39;pwned&#39;&lt;/script&gt;"));
    // With ground truth: the confusion matrix, and the masks the verifier got wrong.
    let index = std::fs::read_to_string(&pages[0]).unwrap();
    assert!(index.contains("<svg") && index.contains("id=\"confusion\""), "the confusion matrix");
    let wrong = report["confusion"]["verifier_wrong"].as_u64().unwrap();
    let flagged = removed
        .iter()
        .chain(lists["kept"].as_array().unwrap())
        .filter(|m| m["verifier_wrong"] == true)
        .count() as u64;
    assert!(flagged <= wrong, "{flagged} flagged of {wrong}");
}

#[test]
fn decisions_made_in_the_browser_change_exactly_those_masks_and_survive_reruns() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let w = verified_run(t.path(), &srv);
    // From a relative `--out`, as the README's example and `make demo` call it: every image
    // and link still leads to its file (the browser script checks each page).
    Curate::new("audit")
        .current_dir(t.path())
        .arg("--out")
        .arg("W")
        .args(["--gt", fixture("synth").to_str().unwrap(), "--dataset", "synth"])
        .set("audit.page_size=5")
        .expect(0);
    let downloads = t.path().join("downloads");
    std::fs::create_dir_all(&downloads).unwrap();
    let mut py = python();
    py.arg(root().join("tests/cli/browser/audit_review.py"))
        .arg(w.join("audit/index.html"))
        .arg(&downloads);
    if let Some(dir) = std::env::var_os("CURATE_KEEP_SHOTS") {
        py.arg(dir);
    }
    let o = run(&mut py);
    assert!(o.status.success(), "the browser run failed: {}", text(&o.stderr));
    let made: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let before = tree(&w.join("labels"));
    let o = Curate::new("review")
        .arg("apply")
        .arg(made["file"].as_str().unwrap())
        .out(&w)
        .arg("--who")
        .arg("test")
        .expect(0);
    assert!(o.stderr().contains("recorded 3 decision(s)"), "{}", o.stderr());
    let log = std::fs::read_to_string(w.join("overrides.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 3);
    assert!(log.contains("\"who\":\"test\""));
    Curate::fixtures_run(&fixture("synth"), &w).vlm(&srv.base_url()).expect(0);
    let after = tree(&w.join("labels"));
    let decided: Vec<(String, u32, &str)> = ["restore", "remove", "relabel"]
        .iter()
        .map(|a| {
            (made[a][0].as_str().unwrap().to_string(), made[a][1].as_u64().unwrap() as u32, *a)
        })
        .collect();
    let touched: std::collections::BTreeSet<String> =
        decided.iter().map(|(i, _, _)| format!("{i}.png")).collect();
    for (k, v) in &before {
        if k.ends_with(".png") && !touched.contains(k) {
            assert!(after[k] == *v, "{k} changed although no decision names it");
        }
    }
    // In the touched panoramas every changed pixel lies in a decided mask, and every
    // decided mask changed some.
    let masks_of = |item: &str| -> BTreeMap<u32, curate::api::BitMask> {
        let p = w.join("work").join(item).join("sam3/masks.json");
        let recs: Vec<curate::api::MaskRecord> =
            serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap();
        recs.into_iter().map(|r| (r.id, r.decode().unwrap())).collect()
    };
    for label in &touched {
        let item = label.trim_end_matches(".png");
        let (a, b) = (
            image::load_from_memory(&before[label]).unwrap().to_luma8(),
            image::load_from_memory(&after[label]).unwrap().to_luma8(),
        );
        let masks = masks_of(item);
        let mine: Vec<&(String, u32, &str)> =
            decided.iter().filter(|(i, _, _)| i == item).collect();
        let mut changed_in = vec![0u64; mine.len()];
        for (x, y, p) in b.enumerate_pixels() {
            if a.get_pixel(x, y) == p {
                continue;
            }
            let inside: Vec<usize> =
                (0..mine.len()).filter(|&k| masks[&mine[k].1].get(x, y)).collect();
            assert!(
                !inside.is_empty(),
                "{item}: pixel ({x}, {y}) changed outside the decided masks"
            );
            for k in inside {
                changed_in[k] += 1;
            }
        }
        for (k, (_, mask, action)) in mine.iter().enumerate() {
            assert!(changed_in[k] > 0, "{item} mask {mask} ({action}) did not change the labels");
        }
    }
    // An override wins on every rerun, also one that asks the verifier again.
    Curate::fixtures_run(&fixture("synth"), &w)
        .vlm(&srv.base_url())
        .arg("--from")
        .arg("verify")
        .expect(0);
    assert_eq!(tree(&w.join("labels")), after);
}

#[test]
fn decisions_that_do_not_fit_the_work_directory_are_refused_before_anything_is_written() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let w = t.path().join("W");
    Curate::fixtures_run(&fixture("synth"), &w)
        .arg("--filter")
        .arg("synth/scene_0000/pano_00")
        .vlm(&srv.base_url())
        .expect(0);
    let write = |decisions: serde_json::Value| {
        let p = t.path().join("d.json");
        let file = serde_json::json!({"format": "curate-decisions/1", "decisions": decisions});
        std::fs::write(&p, serde_json::to_vec(&file).unwrap()).unwrap();
        p
    };
    let item = "synth/scene_0000/pano_00";
    for (d, says) in [
        (serde_json::json!([{"item": item, "mask": 9999, "action": "remove"}]), "no such mask"),
        (
            serde_json::json!([{"item": "../../etc/x", "mask": 0, "action": "remove"}]),
            "dataset/scene/image",
        ),
        (
            serde_json::json!([{"item": item, "mask": 0, "action": "relabel", "label": "spaceship"}]),
            "not a class",
        ),
        (
            serde_json::json!([{"item": item, "mask": 0, "action": "explode"}]),
            "not a decisions file",
        ),
    ] {
        let o = Curate::new("review").arg("apply").arg(write(d)).out(&w).expect(1);
        assert!(o.stderr().contains(says), "{says}: {}", o.stderr());
        assert!(!w.join("overrides.jsonl").exists(), "nothing written");
    }
}
