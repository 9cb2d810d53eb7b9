//! Tests of the ablation's settings, sweeps, tables and plot.

use super::*;

#[test]
fn grids_and_sweeps_expand_into_named_settings() {
    let s = settings(
        Some("5x3,4x2"),
        &["match.iou_threshold=0.5,0.7".into(), "verify.enabled=false".into()],
    )
    .unwrap();
    let names: Vec<&str> = s.iter().map(|x| x.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "grid_5x3_match.iou_threshold_0.5",
            "grid_5x3_match.iou_threshold_0.7",
            "grid_4x2_match.iou_threshold_0.5",
            "grid_4x2_match.iou_threshold_0.7"
        ]
    );
    assert_eq!(s[0].crops, Some(15));
    assert!(s[0].sets.contains(&"projection.views=5".to_string()));
    assert_eq!(s[0].sets.last().map(String::as_str), Some("verify.enabled=false"));
    assert_eq!(settings(Some("all"), &[]).unwrap().len(), 8);
    // An array is one value, not a sweep; quoted parts keep their commas.
    let (fixed, swept) = sweeps(&["runtime.providers=[\"cuda\", \"cpu\"]".into()]).unwrap();
    assert_eq!((fixed.len(), swept.len()), (1, 0));
    let prompts = "verify.prompt=\"Is this a {lbl}, really, truly?\",\"A {lbl}?\"".to_string();
    let s2 = settings(None, &[prompts]).unwrap();
    assert_eq!(s2.len(), 2);
    assert_eq!(s2[0].sets, ["verify.prompt=\"Is this a {lbl}, really, truly?\""]);
    assert_eq!(s2[0].name, "verify.prompt_1");
    assert_eq!(s2[1].name, "verify.prompt_A__lbl__");
    assert!(settings(Some("6x3"), &[]).unwrap_err().to_string().contains("no grid `6x3`"));
    // Neither grids nor a sweep: the paper's eight grids.
    assert_eq!(settings(None, &[]).unwrap().len(), 8);
}

#[test]
fn the_papers_figures_are_there_for_the_datasets_it_reports() {
    let p = paper_figures("stanford2d3d").unwrap();
    assert_eq!(p["crop_grid"]["5x3"][0], 53.85);
    assert_eq!(p["curation"]["verified"], 55.08);
    assert!(paper_figures("synth").is_none());
}
