//! `curate ablate`: its figures are what separate runs and evals give, SAM3 runs once per
//! panorama across the crop grids (by fingerprint, from the run records), and a killed
//! ablation resumes to the same table without recomputing what was done.

use std::path::Path;
use std::time::Duration;

use crate::util::*;
use testkit::TestServer;

/// `curate ablate` on the fixtures, with the fixture models.
fn ablate(out: &Path) -> Curate {
    Curate::new("ablate")
        .input(&fixture("synth"))
        .arg("--gt")
        .arg(fixture("synth"))
        .args(["--dataset", "synth"])
        .out(out)
        .config(&root().join("configs/fixtures.toml"))
        .arg("--quiet")
}

/// The `--set`s of a paper grid, read from its committed config.
fn grid_sets(grid: &str) -> Vec<String> {
    let text =
        std::fs::read_to_string(root().join(format!("configs/ablation/grid_{grid}.toml"))).unwrap();
    let t: toml::Table = text.parse().unwrap();
    t["projection"].as_table().unwrap().iter().map(|(k, v)| format!("projection.{k}={v}")).collect()
}

fn score<'a>(a: &'a serde_json::Value, setting: &str, stage: &str) -> &'a serde_json::Value {
    a["scores"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["setting"] == setting && s["stage"] == stage)
        .unwrap_or_else(|| panic!("no score for {setting} {stage}"))
}

/// Sum over the settings of a stage's `ran` / `reused` counts in the ablation's JSON.
fn work_total(a: &serde_json::Value, what: &str, stage: &str) -> u64 {
    a["work"].as_object().unwrap().values().map(|w| w[what][stage].as_u64().unwrap_or(0)).sum()
}

#[test]
fn the_table_equals_separate_runs_and_evals_per_grid() {
    let t = tmp();
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let url = format!("verify.base_url={}", srv.base_url());
    let a = ablate(t.path())
        .args(["--grids", "5x3,4x2", "--json"])
        .set(&url)
        .set("verify.backoff_base_s=0.05")
        .expect(0)
        .json();
    // 6 panoramas: SAM3 once for both grids.
    assert_eq!(work_total(&a, "ran", "sam3"), 6, "{}", a["work"]);
    assert_eq!(work_total(&a, "reused", "sam3"), 6, "{}", a["work"]);
    for grid in ["5x3", "4x2"] {
        let w = t.path().join(format!("separate_{grid}"));
        let mut run = Curate::fixtures_run(&fixture("synth"), &w)
            .vlm(&srv.base_url())
            .set("verify.backoff_base_s=0.05")
            .arg("--quiet");
        for s in grid_sets(grid) {
            run = run.set(&s);
        }
        run.expect(0);
        let setting = format!("grid_{grid}");
        // The labels themselves are the same bytes.
        assert_eq!(
            tree(&w.join("labels")),
            tree(&t.path().join("ablate").join(&setting).join("labels")),
            "{setting}: labels"
        );
        for stage in ["raw", "matched", "verified"] {
            let e = Curate::new("eval")
                .out(&w)
                .arg("--gt")
                .arg(fixture("synth"))
                .args(["--dataset", "synth", "--stage", stage, "--json"])
                .config(&root().join("configs/fixtures.toml"))
                .expect(0)
                .json();
            let s = score(&a, &setting, stage);
            assert_eq!(s["miou"], e["miou"], "{setting} {stage} mIoU");
            assert_eq!(s["macc"], e["macc"], "{setting} {stage} mAcc");
            assert_eq!(s["images"], e["images"], "{setting} {stage} images");
            if stage == "verified" {
                assert_eq!(s["verifier"], e["verifier"], "{setting}: verifier figures");
                let removed = e["verifier"]["wrong_removed"].as_u64().unwrap()
                    + e["verifier"]["correct_removed"].as_u64().unwrap();
                assert!(removed > 0, "the fixtures' confused class is removed");
            }
        }
    }
    // The table, the JSON and the plot are in WORK/ablate/.
    let md = std::fs::read_to_string(t.path().join("ablate/ablation.md")).unwrap();
    assert!(md.contains("| grid_5x3 | 15 |") && md.contains("| grid_4x2 | 8 |"), "{md}");
    let png = image::open(t.path().join("ablate/ablation.png")).unwrap();
    assert!(png.width() >= 640 && png.height() >= 400);
}

#[test]
fn sam3_runs_once_per_panorama_for_all_eight_grids() {
    let t = tmp();
    let a = ablate(t.path()).args(["--no-verify", "--json"]).expect(0).json();
    assert_eq!(a["settings"].as_array().unwrap().len(), 8, "no --grids: the paper's eight");
    // From the run records, over the eight settings: 6 panoramas, SAM3's model ran once
    // each; the other seven settings took its masks from the shared store.
    assert_eq!(work_total(&a, "ran", "sam3"), 6, "{}", a["work"]);
    assert_eq!(work_total(&a, "reused", "sam3"), 7 * 6, "{}", a["work"]);
    // The crop grid changes what PanSt3R sees: it ran for every setting.
    assert_eq!(work_total(&a, "ran", "panst3r"), 8 * 6, "{}", a["work"]);
    for setting in a["work"].as_object().unwrap().keys() {
        let runs =
            std::fs::read_dir(t.path().join("ablate").join(setting).join("runs")).unwrap().count();
        assert_eq!(runs, 1, "{setting}: one run record");
    }
    // A setting that changes SAM3's parameters gets its own SAM3 run.
    let b = ablate(t.path())
        .args(["--no-verify", "--json", "--grids", "5x3", "--set", "sam3.pred_iou_thresh=0.8,0.7"])
        .expect(0)
        .json();
    let names: Vec<&str> =
        b["settings"].as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["grid_5x3_sam3.pred_iou_thresh_0.8", "grid_5x3_sam3.pred_iou_thresh_0.7"]);
    // 0.8 is the fixtures' own threshold: its masks are in the store already; 0.7 is new.
    assert_eq!(
        b["work"]["grid_5x3_sam3.pred_iou_thresh_0.8"]["reused"]["sam3"], 6,
        "{}",
        b["work"]
    );
    assert_eq!(b["work"]["grid_5x3_sam3.pred_iou_thresh_0.7"]["ran"]["sam3"], 6, "{}", b["work"]);
}

#[test]
fn a_killed_ablation_resumes_to_the_same_table_without_redoing_finished_settings() {
    let t = tmp();
    let grids = ["--grids", "5x3,4x2,4x3", "--no-verify"];
    let clean = t.path().join("clean");
    ablate(&clean).args(grids).expect(0);

    let w = t.path().join("W");
    let mut child = ablate(&w).args(grids).spawn();
    // Kill once the second setting has finished an item: the first is done, the second not.
    let second = w.join("ablate/grid_4x2/work");
    let started = std::time::Instant::now();
    loop {
        let done = tree(&second).keys().filter(|k| k.ends_with("export/stage.json")).count();
        if done >= 1 || started.elapsed() > Duration::from_secs(300) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    assert!(!child.wait().unwrap().success(), "killed before it finished");
    assert!(!w.join("ablate/ablation.md").exists(), "killed before the tables");

    let a = ablate(&w).args(grids).arg("--json").expect(0).json();
    assert_eq!(
        std::fs::read_to_string(w.join("ablate/ablation.md")).unwrap(),
        std::fs::read_to_string(clean.join("ablate/ablation.md")).unwrap(),
        "the same table"
    );
    // The finished setting recomputed nothing; no setting ran SAM3 again.
    let first = &a["work"]["grid_5x3"];
    for (stage, n) in first["ran"].as_object().unwrap() {
        assert_eq!(n, 0, "grid_5x3 {stage}: done before the kill, not rerun");
    }
    assert_eq!(work_total(&a, "ran", "sam3"), 0, "{}", a["work"]);
    // The interrupted setting finished what was missing only.
    let export_ran = a["work"]["grid_4x2"]["ran"]["export"].as_u64().unwrap();
    assert!(export_ran < 6, "grid_4x2 resumed ({export_ran} of 6 exported anew)");
}
