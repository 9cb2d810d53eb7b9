//! Stage `consensus` on `curate synth --layout realsee3d` scenes with the test VLM server: it
//! beats the verified map on 2D mIoU and cross-view consistency, a scene of one panorama and
//! a panorama without depth pass unchanged (said in `consensus.json`), a changed panorama
//! reruns its own scene's consensus only, and kill -9 during consensus loses nothing.

use std::path::{Path, PathBuf};

use crate::util::*;
use testkit::TestServer;

/// Three Realsee3D scenes of three viewpoints at 512×256: `scene_0001` is cut down to its
/// first viewpoint (a scene of one panorama) and `scene_0002`'s viewpoint 2 loses its depth.
fn scenes(dir: &Path) -> PathBuf {
    let input = dir.join("in");
    Curate::new("synth")
        .args(["--layout", "realsee3d", "--scenes", "3", "--panos", "3", "--width", "512"])
        .out(&input)
        .expect(0);
    let one = input.join("scene_0001");
    for vp in ["1", "2"] {
        std::fs::remove_dir_all(one.join("viewpoints").join(vp)).unwrap();
    }
    std::fs::write(one.join("viewpoints.txt"), "0\n").unwrap();
    std::fs::write(one.join("covisibility.txt"), "1.000000\n").unwrap();
    std::fs::remove_file(input.join("scene_0002/viewpoints/2/depth_image.png")).unwrap();
    input
}

fn run(input: &Path, w: &Path, srv: &TestServer) -> Curate {
    Curate::fixtures_run(input, w)
        .vlm(&srv.base_url())
        .set("consensus.enabled=true")
        .set("erp.width=512")
}

fn consensus_file(w: &Path, scene: &str, vp: &str) -> serde_json::Value {
    json(&w.join(format!("work/realsee3d/{scene}/{vp}/consensus/consensus.json")))
}

fn ran(w: &Path, stage: &str) -> u64 {
    latest_run(w)["totals"][stage]["ran"].as_u64().unwrap_or(0)
}

fn eval(w: &Path, gt: &Path, stage: &str) -> serde_json::Value {
    Curate::new("eval")
        .out(w)
        .arg("--gt")
        .arg(gt)
        .args(["--dataset", "synth", "--stage", stage, "--json"])
        .expect(0)
        .json()
}

#[test]
fn consensus_beats_the_verified_map_and_reruns_only_the_scene_that_changed() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let input = scenes(t.path());
    let w = t.path().join("W");
    run(&input, &w, &srv).expect(0);
    assert_eq!(ran(&w, "consensus"), 7);

    // Alone in its scene, or without depth: the labels pass unchanged, and the file says why.
    let alone = consensus_file(&w, "scene_0001", "0");
    assert!(alone["passed_unchanged"].as_str().unwrap().contains("only panorama"), "{alone}");
    let no_depth = consensus_file(&w, "scene_0002", "2");
    assert!(no_depth["passed_unchanged"].as_str().unwrap().contains("no depth"), "{no_depth}");
    let verified = |scene: &str, vp: &str, file: &str| {
        std::fs::read(w.join(format!("work/realsee3d/{scene}/{vp}/{file}"))).unwrap()
    };
    assert_eq!(
        verified("scene_0001", "0", "consensus/semantic_consensus.png"),
        verified("scene_0001", "0", "verify/semantic_verified.png")
    );
    // Its neighbours leave it out, saying why.
    let beside = consensus_file(&w, "scene_0002", "0");
    let skipped: Vec<&serde_json::Value> =
        beside["neighbours"].as_array().unwrap().iter().filter(|n| n["used"] == false).collect();
    assert_eq!(skipped.len(), 1, "{beside}");
    assert_eq!(skipped[0]["image"], "2");
    assert!(skipped[0]["skipped"].as_str().unwrap().contains("no depth"), "{beside}");
    assert_eq!(beside["neighbours"][0]["used"], true);

    // Better than the verified map it started from, on both figures.
    let (v, c) = (eval(&w, &input, "verified"), eval(&w, &input, "consensus"));
    let f = |r: &serde_json::Value, k: &str| r.pointer(k).and_then(|x| x.as_f64()).unwrap();
    eprintln!(
        "mIoU verified {} consensus {}; consistency verified {} consensus {}",
        f(&v, "/miou"),
        f(&c, "/miou"),
        f(&v, "/multi_view/consistency"),
        f(&c, "/multi_view/consistency")
    );
    assert!(f(&c, "/miou") > f(&v, "/miou") + 0.02, "consensus mIoU must beat verified");
    assert!(
        f(&c, "/multi_view/consistency") > f(&v, "/multi_view/consistency") + 0.05,
        "consensus must make the views agree more"
    );
    assert_eq!(c["multi_view"]["scenes"], 3);
    assert_eq!(c["multi_view"]["panoramas"], 6, "the panorama without depth is not lifted");

    // Nothing changed: nothing runs, and no item even enters the pipeline (its record, poses
    // included, reads back equal to what discovery finds).
    run(&input, &w, &srv).expect(0);
    assert_eq!(ran(&w, "consensus"), 0);
    assert_eq!(latest_run(&w)["already_done"], 7);
    // One panorama's depth changes: that scene's consensus reruns, for each of its panoramas,
    // and nothing else does.
    let depth = input.join("scene_0000/viewpoints/1/depth_image.png");
    let f = std::fs::File::options().write(true).open(&depth).unwrap();
    f.set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(5)).unwrap();
    drop(f);
    run(&input, &w, &srv).expect(0);
    assert_eq!(ran(&w, "consensus"), 3);
    for stage in ["project", "sam3", "panst3r", "match", "verify"] {
        assert_eq!(ran(&w, stage), 0, "{stage} must not rerun for a depth change");
    }
    // Export follows its consensus (its input's fingerprint changed, not necessarily its map).
    assert_eq!(ran(&w, "export"), 3);
    // One panorama's image changes: its own stages rerun, and in the same run the consensus
    // of every panorama of its scene (the others' inputs changed during the run).
    let vps = input.join("scene_0000/viewpoints");
    std::fs::copy(vps.join("0/panoImage_512.jpg"), vps.join("2/panoImage_512.jpg")).unwrap();
    run(&input, &w, &srv).expect(0);
    assert_eq!(ran(&w, "verify"), 1);
    assert_eq!(ran(&w, "consensus"), 3);
    run(&input, &w, &srv).expect(0);
    assert_eq!(ran(&w, "consensus"), 0, "one run was enough");
}

#[test]
fn kill_9_during_consensus_then_rerun_gives_the_outputs_of_an_uninterrupted_run() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let input = scenes(t.path());
    let clean = t.path().join("clean");
    run(&input, &clean, &srv).expect(0);
    let w = t.path().join("W");
    run(&input, &w, &srv).expect(0);
    // Time a forced consensus rerun, then kill such reruns at random moments.
    let started = std::time::Instant::now();
    run(&input, &w, &srv).args(["--from", "consensus"]).expect(0);
    let full = started.elapsed();
    let kills = crash_kills(4);
    let moments = kill_moments(0x2545_f491_4f6c_dd1d, full, kills);
    for &at in &moments {
        let mut child = run(&input, &w, &srv).args(["--from", "consensus", "--quiet"]).spawn();
        std::thread::sleep(at);
        let _ = child.kill();
        let _ = child.wait();
    }
    run(&input, &w, &srv).expect(0);
    eprintln!("{kills} kills at {moments:?} of a {full:?} consensus rerun");
    let keep = |k: &String| {
        (k.contains("/consensus/") || k.starts_with("labels/")) && !k.ends_with("stage.json")
    };
    let a: Vec<(String, Vec<u8>)> = tree(&clean).into_iter().filter(|(k, _)| keep(k)).collect();
    let b: Vec<(String, Vec<u8>)> = tree(&w).into_iter().filter(|(k, _)| keep(k)).collect();
    assert_eq!(
        a.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.iter().map(|x| &x.0).collect::<Vec<_>>(),
        "the same files as an uninterrupted run"
    );
    for ((k, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{k} differs from the uninterrupted run");
    }
    let left: Vec<String> = tree(&w).into_keys().filter(|k| k.ends_with(".tmp")).collect();
    assert!(left.is_empty(), "no temporary file is left: {left:?}");
    // What a kill can leave at any moment, planted where no stage runs again to clear it: in
    // a panorama that is done, and beside a point cloud that is up to date.
    let staging = w.join("work/realsee3d/scene_0000/1/.consensus.staging");
    std::fs::create_dir_all(&staging).unwrap();
    for p in [
        w.join("work/realsee3d/scene_0000/0/.item.json.99999.tmp"),
        w.join("scenes/realsee3d/scene_0000/.points.ply.99999.tmp"),
        staging.join(".semantic_consensus.png.99999.tmp"),
    ] {
        std::fs::write(p, b"partial").unwrap();
    }
    run(&input, &w, &srv).expect(0);
    assert_eq!(ran(&w, "consensus"), 0, "everything was done");
    let left: Vec<String> = tree(&w).into_keys().filter(|k| k.ends_with(".tmp")).collect();
    assert!(left.is_empty(), "a rerun clears what a kill left: {left:?}");
    assert!(!staging.exists(), "and the staging directory of a stage that is done");
}

/// The points of a binary PLY as `curate` writes it: `(xyz, class, view)` each.
fn read_ply(path: &Path) -> Vec<([f32; 3], u8, u16)> {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&bytes[..end]).to_string();
    assert!(header.contains("format binary_little_endian 1.0"), "{header}");
    let n: usize =
        header.lines().find_map(|l| l.strip_prefix("element vertex ")).unwrap().parse().unwrap();
    let body = &bytes[end..];
    assert_eq!(body.len(), n * 24, "24 bytes a point");
    body.chunks_exact(24)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes(c[i..i + 4].try_into().unwrap());
            let view = i32::from_le_bytes(c[20..24].try_into().unwrap());
            ([f(0), f(4), f(8)], c[15], u16::try_from(view).unwrap())
        })
        .collect()
}

#[test]
fn the_scene_point_cloud_equals_numpys_lifting_to_a_millimetre_and_carries_the_labels() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let input = t.path().join("in");
    Curate::new("synth")
        .args(["--layout", "realsee3d", "--scenes", "1", "--panos", "2", "--width", "512"])
        .out(&input)
        .expect(0);
    let w = t.path().join("W");
    run(&input, &w, &srv).set("consensus.voxel_m=0").expect(0);
    let ply = w.join("scenes/realsee3d/scene_0000/points.ply");
    let points = read_ply(&ply);
    let mut at = 0;
    for (view, vp) in ["0", "1"].iter().enumerate() {
        let vp_dir = input.join("scene_0000/viewpoints").join(vp);
        let out = t.path().join(format!("numpy_{vp}.f64"));
        let o = crate::util::run(
            python().arg(root().join("tools/reference/lift_realsee.py")).arg(&vp_dir).arg(&out),
        );
        assert_eq!(code(&o), 0, "{}", text(&o.stderr));
        let numpy: Vec<f64> = std::fs::read(&out)
            .unwrap()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        let labels = image::open(
            w.join(format!("work/realsee3d/scene_0000/{vp}/consensus/semantic_consensus.png")),
        )
        .unwrap()
        .to_luma8();
        let mut worst: f64 = 0.0;
        for (k, q) in numpy.chunks_exact(3).enumerate() {
            if q[0].is_nan() {
                continue;
            }
            let (xyz, class, v) = points[at];
            at += 1;
            assert_eq!(v as usize, view, "points come view by view");
            for i in 0..3 {
                worst = worst.max((xyz[i] as f64 - q[i]).abs());
            }
            // Depth and labels are both 512×256 here: the point's class is its pixel's.
            let (x, y) = (k as u32 % 512, k as u32 / 512);
            assert_eq!(class, labels.get_pixel(x, y).0[0], "view {vp} pixel ({x}, {y})");
        }
        assert!(worst < 1e-3, "view {vp}: worst difference {worst} m");
    }
    assert_eq!(at, points.len(), "no point the numpy lifting does not have");
    // A real reader (plyfile) sees the same points and properties.
    let script = "import sys, plyfile\n\
        v = plyfile.PlyData.read(sys.argv[1])['vertex']\n\
        print(len(v), sorted(p.name for p in v.properties), int(v['class'].astype(int).sum()), \
        format(float(v['x'][0]), '.4f'))";
    let o = crate::util::run(python().args(["-c", script]).arg(&ply));
    assert_eq!(code(&o), 0, "{}", text(&o.stderr));
    let classes: u64 = points.iter().map(|p| p.1 as u64).sum();
    let want = format!(
        "{} ['blue', 'class', 'green', 'instance', 'red', 'view', 'x', 'y', 'z'] {classes} {:.4}",
        points.len(),
        points[0].0[0]
    );
    assert_eq!(text(&o.stdout).trim(), want);
    // Voxel-downsampled by default: far fewer points, one per 5 cm voxel.
    let w2 = t.path().join("W2");
    run(&input, &w2, &srv).expect(0);
    let coarse = read_ply(&w2.join("scenes/realsee3d/scene_0000/points.ply"));
    assert!(coarse.len() * 4 < points.len(), "{} of {}", coarse.len(), points.len());
    // A rerun with nothing changed leaves the cloud as it is.
    let before = std::fs::metadata(&ply).unwrap().modified().unwrap();
    run(&input, &w, &srv).set("consensus.voxel_m=0").expect(0);
    assert_eq!(std::fs::metadata(&ply).unwrap().modified().unwrap(), before);

    // `curate pack` of the consensus map carries the scene's cloud, byte for byte.
    let pack = |to: &Path| {
        Curate::new("pack").out(&w).arg("--to").arg(to).args(["--format", "hf", "--json"])
    };
    let to = t.path().join("pack");
    let report = pack(&to).expect(0).json();
    assert_eq!(report["label_source"], "consensus", "{report}");
    assert_eq!(report["point_clouds"], 1, "{report}");
    let packed = to.join("scenes/realsee3d/scene_0000/points.ply");
    assert!(std::fs::read(&packed).unwrap() == std::fs::read(&ply).unwrap());
    // A cloud not made from the packed consensus results is left out, and counted.
    let meta = ply.with_file_name("points.json");
    let text = std::fs::read_to_string(&meta).unwrap();
    std::fs::write(&meta, text.replace("\"made_from\": \"", "\"made_from\": \"stale")).unwrap();
    let report = pack(&to).expect(0).json();
    assert_eq!(report["point_clouds_missing"], 1, "{report}");
    assert!(report.get("point_clouds").is_none(), "{report}");
    assert!(!packed.exists(), "a stale cloud is not packed");
}

fn verify_stat(w: &Path, key: &str) -> u64 {
    latest_run(w)["totals"]["verify"]["stats"][key].as_f64().unwrap_or(0.0) as u64
}

#[test]
fn shared_verdicts_save_requests_and_consensus_gives_each_shared_mask_its_objects_verdict() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let input = scenes(t.path());
    let (alone, w) = (t.path().join("alone"), t.path().join("W"));
    run(&input, &alone, &srv).expect(0);
    let share = |w: &Path| run(&input, w, &srv).set("verify.share_across_views=true");
    let out = share(&w).expect(0);
    // Every labelled mask is asked or shared, and each shared one is a request saved.
    let (asked, shared) = (verify_stat(&w, "asked"), verify_stat(&w, "shared"));
    assert_eq!(verify_stat(&alone, "shared"), 0);
    assert_eq!(asked + shared, verify_stat(&alone, "asked"), "the same labelled masks");
    assert!(
        shared * 5 >= asked,
        "the views of these rooms overlap: {shared} shared, {asked} asked"
    );
    assert!(
        out.stderr().contains(&format!("{shared} mask(s) took the verdict")),
        "{}",
        out.stderr()
    );
    assert_eq!(
        latest_run(&w)["totals"]["consensus"]["stats"]["shared"].as_f64(),
        Some(shared as f64)
    );

    // A mask takes the verdict of another panorama's mask of the same object (the view of it
    // with the most pixels asks), and consensus gives it what that mask's verdict made of it.
    let item = |scene: &str, vp: &str| w.join(format!("work/realsee3d/{scene}/{vp}"));
    let mut outcomes = std::collections::BTreeMap::<String, u32>::new();
    for scene in ["scene_0000", "scene_0002"] {
        for vp in ["0", "1", "2"] {
            let file = consensus_file(&w, scene, vp);
            let listed = json(&item(scene, vp).join("verify/shared.json"));
            let n = listed["masks"].as_array().map_or(0, Vec::len);
            assert_eq!(file["shared"].as_array().map_or(0, Vec::len), n, "{scene}/{vp}");
            for e in file["shared"].as_array().into_iter().flatten() {
                let (from, mask) = (e["from_image"].as_str().unwrap(), e["from_mask"].as_u64());
                assert_ne!(from, vp, "{scene}/{vp} shares with another panorama: {e}");
                let verdicts =
                    std::fs::read_to_string(item(scene, from).join("verify/verdicts.jsonl"))
                        .unwrap();
                let v: serde_json::Value = verdicts
                    .lines()
                    .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
                    .find(|v| v["mask"].as_u64() == mask)
                    .unwrap_or_else(|| panic!("{e}: the end of the chain was asked"));
                let outcome = e["outcome"].as_str().unwrap();
                assert_eq!(outcome == "removed", v["removed"] == true, "{e} against {v}");
                assert_eq!(e["label"].is_null(), outcome == "removed", "{e}");
                *outcomes.entry(outcome.to_string()).or_default() += 1;
            }
        }
    }
    assert!(outcomes.get("kept").copied().unwrap_or(0) > 0, "{outcomes:?}");
    // And the labels stay as good as with every mask asked.
    let (a, b) = (eval(&alone, &input, "consensus"), eval(&w, &input, "consensus"));
    let miou = |r: &serde_json::Value| r["miou"].as_f64().unwrap();
    eprintln!("consensus mIoU every mask asked {} shared {}; {outcomes:?}", miou(&a), miou(&b));
    assert!(miou(&b) > miou(&a) - 0.02, "sharing costs at most 2 points here");

    // The audit shows consensus beside each verdict, and lists a mask a shared verdict
    // removed with the verifier's removals, saying whose verdict it was.
    let audit = Curate::new("audit").out(&w).arg("--json").expect(0).json();
    assert_eq!(audit["consensus"]["shared verdicts applied"], shared, "{}", audit["consensus"]);
    assert!(audit["consensus"]["confirmed"].as_u64().unwrap() > 0, "{}", audit["consensus"]);
    let rows: Vec<&serde_json::Value> =
        audit["lists"].as_object().unwrap().values().flat_map(|l| l.as_array().unwrap()).collect();
    let voted = rows.iter().find(|r| r["consensus"]["decision"] == "confirmed").unwrap();
    assert!(!voted["consensus"]["votes"].as_array().unwrap().is_empty(), "{voted}");
    let removed: Vec<_> =
        rows.iter().filter(|r| r["verdict"] == "shared" && r["removed"] == true).collect();
    assert_eq!(removed.len() as u32, outcomes.get("removed").copied().unwrap_or(0), "{removed:?}");
    for r in &removed {
        assert_eq!(r["list"], "removed", "{r}");
        assert!(r["consensus"]["shared"].as_str().unwrap().contains("the verdict of"), "{r}");
    }
    Curate::new("audit").out(&w).expect(0);
    let page = std::fs::read_to_string(w.join("audit/lists/removed.html")).unwrap_or_default()
        + &std::fs::read_to_string(w.join("audit/index.html")).unwrap();
    assert!(page.contains("consensus decisions"), "the index counts consensus's decisions");

    // Sharing is a scene stage's input: nothing changed, nothing runs.
    share(&w).expect(0);
    assert_eq!(ran(&w, "verify"), 0);
    assert_eq!(latest_run(&w)["already_done"], 7);
    // Without consensus nothing would apply the shared verdicts: refused, naming the key.
    let refused = Curate::fixtures_run(&input, &t.path().join("X"))
        .vlm(&srv.base_url())
        .set("verify.share_across_views=true")
        .expect(1);
    assert!(refused.stderr().contains("verify.share_across_views"), "{}", refused.stderr());
    assert!(refused.stderr().contains("consensus.enabled"), "{}", refused.stderr());
}

#[test]
fn ablate_sweeps_a_consensus_key_and_scores_the_consensus_map_as_eval_does() {
    let srv = TestServer::start(0, "curate-test-vlm").unwrap();
    let t = tmp();
    let input = scenes(t.path());
    let out = t.path().join("A");
    let a = Curate::new("ablate")
        .input(&input)
        .arg("--gt")
        .arg(&input)
        .args(["--dataset", "synth", "--json", "--quiet"])
        .out(&out)
        .config(&root().join("configs/fixtures.toml"))
        .set(&format!("verify.base_url={}", srv.base_url()))
        .set("consensus.enabled=true")
        .set("erp.width=512")
        .set("consensus.min_seen=0.2,0.95")
        .expect(0)
        .json();
    // The upstream stages run once for both settings (7 panoramas): only consensus differs.
    let work = |what: &str, stage: &str| -> u64 {
        a["work"].as_object().unwrap().values().map(|w| w[what][stage].as_u64().unwrap_or(0)).sum()
    };
    assert_eq!(work("ran", "verify"), 7, "{}", a["work"]);
    assert_eq!(work("ran", "consensus"), 14, "{}", a["work"]);
    let mut mious = Vec::new();
    for setting in ["consensus.min_seen_0.2", "consensus.min_seen_0.95"] {
        let s = a["scores"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["setting"] == setting && s["stage"] == "consensus")
            .unwrap_or_else(|| panic!("no consensus score for {setting}: {}", a["scores"]));
        let e = eval(&out.join("ablate").join(setting), &input, "consensus");
        assert_eq!(s["miou"], e["miou"], "{setting}");
        assert_eq!(s["consistency"], e["multi_view"]["consistency"], "{setting}");
        assert_eq!(s["miou_3d"], e["multi_view"]["miou_3d"], "{setting}");
        mious.push(e["miou"].as_f64().unwrap());
    }
    assert_ne!(mious[0], mious[1], "the swept key changes the consensus map");
    let md = std::fs::read_to_string(out.join("ablate/ablation.md")).unwrap();
    assert!(md.contains("consensus mIoU") && md.contains("### Across views"), "{md}");
}
