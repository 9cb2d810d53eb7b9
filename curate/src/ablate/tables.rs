//! The ablation's tables: the paper's figures beside the measured ones, as Markdown.

use std::collections::BTreeMap;

use super::Ablation;

const PAPER: &str = include_str!("../../../configs/paper_figures.toml");

fn paper() -> Option<toml::Table> {
    PAPER.parse().ok()
}

/// The paper's figures for `dataset`: the crop-grid row per grid (mIoU, mAcc) and the
/// curation rows; `None` for a dataset the paper does not report.
pub fn paper_figures(dataset: &str) -> Option<serde_json::Value> {
    let t = paper()?;
    let col = match dataset {
        "scannetpp" => 0,
        "stanford2d3d" => 2,
        "tof360" => 4,
        _ => return None,
    };
    let crop = t.get("crop_grid")?.as_table()?;
    let grids: BTreeMap<String, [f64; 2]> = crop
        .iter()
        .filter_map(|(g, v)| {
            let a = v.as_array()?;
            Some((g.clone(), [a.get(col)?.as_float()?, a.get(col + 1)?.as_float()?]))
        })
        .collect();
    let curation = t
        .get("curation")
        .and_then(|c| c.get(dataset))
        .map(|v| serde_json::to_value(v).unwrap_or_default());
    Some(serde_json::json!({
        "crop_grid_source": crop.get("source").and_then(|s| s.as_str()),
        "crop_grid": grids,
        "curation_source": t.get("curation").and_then(|c| c.get("source")).and_then(|s| s.as_str()),
        "curation": curation,
    }))
}

fn pct(v: f64) -> String {
    format!("{:.2}", 100.0 * v)
}

/// The two tables as Markdown: per setting × stage (mIoU / mAcc, the paper's beside where
/// it reports the dataset), and the curation steps with the verifier's removals.
pub fn markdown(a: &Ablation) -> String {
    let score = |s: &str, st: &str| a.scores.iter().find(|x| x.setting == s && x.stage == st);
    let stages: Vec<&str> = ["raw", "matched", "verified", "consensus"]
        .into_iter()
        .filter(|st| *st != "consensus" || a.scores.iter().any(|x| x.stage == *st))
        .collect();
    let paper_grid = |g: &Option<String>| -> Option<[f64; 2]> {
        let p = a.paper.as_ref()?;
        let v = p.get("crop_grid")?.get(g.as_ref()?)?;
        Some([v.get(0)?.as_f64()?, v.get(1)?.as_f64()?])
    };
    let has_grids = a.settings.iter().any(|s| s.grid.is_some());
    let mut md =
        format!("### Settings ({}, classes {}; mIoU / mAcc in %)\n\n", a.dataset, a.classes);
    md.push_str("| setting | crops |");
    for st in &stages {
        md.push_str(&format!(" {st} mIoU | {st} mAcc |"));
    }
    if has_grids && a.paper.is_some() {
        md.push_str(" paper raw mIoU | paper raw mAcc |");
    }
    md.push('\n');
    md.push_str("|---|---|");
    for _ in &stages {
        md.push_str("---|---|");
    }
    if has_grids && a.paper.is_some() {
        md.push_str("---|---|");
    }
    md.push('\n');
    for s in &a.settings {
        md.push_str(&format!("| {} | {} |", s.name, s.crops.map_or("-".into(), |c| c.to_string())));
        for st in &stages {
            match score(&s.name, st) {
                Some(x) => md.push_str(&format!(" {} | {} |", pct(x.miou), pct(x.macc))),
                None => md.push_str(" - | - |"),
            }
        }
        if has_grids && a.paper.is_some() {
            match paper_grid(&s.grid) {
                Some([m, c]) => md.push_str(&format!(" {m:.2} | {c:.2} |")),
                None => md.push_str(" - | - |"),
            }
        }
        md.push('\n');
    }
    if let Some(p) = &a.paper
        && let Some(src) = p.get("crop_grid_source").and_then(|s| s.as_str())
        && has_grids
    {
        md.push_str(&format!("\nPaper: {src}.\n"));
    }
    md.push_str(&across_views(a, &stages));
    // Relabelling settings (`verify.on_incorrect = "relabel"`) add what the class question did.
    let relabels = a
        .scores
        .iter()
        .filter_map(|x| x.verifier.as_ref())
        .any(|v| v.relabelled_right + v.relabelled_wrong + v.reconfirmed > 0);
    md.push_str("\n### Curation steps (mIoU in %; verifier removals)\n\n| setting | PanSt3R raw | + SAM3 | + VLM | wrong removed | correct removed |");
    md.push_str(if relabels {  " relabelled right | relabelled wrong | recovered | kept by class question |\n|---|---|---|---|---|---|---|---|---|---|\n" } else { "\n|---|---|---|---|---|---|\n" });
    let frac = |a: u64, b: u64| {
        if b == 0 {
            "-".to_string()
        } else {
            format!("{a}/{b} ({:.1}%)", 100.0 * a as f64 / b as f64)
        }
    };
    for s in &a.settings {
        let m = |st: &str| score(&s.name, st).map_or("-".into(), |x| pct(x.miou));
        let v = score(&s.name, "verified").and_then(|x| x.verifier.clone());
        let (wr, cr) = match &v {
            Some(v) => (frac(v.wrong_removed, v.mislabeled), frac(v.correct_removed, v.correct)),
            None => ("-".into(), "-".into()),
        };
        md.push_str(&format!(
            "| {} | {} | {} | {} | {wr} | {cr} |",
            s.name,
            m("raw"),
            m("matched"),
            m("verified")
        ));
        if relabels {
            match &v {
                Some(v) => md.push_str(&format!(
                    " {} | {} | {} | {} |",
                    v.relabelled_right, v.relabelled_wrong, v.recovered, v.reconfirmed
                )),
                None => md.push_str(" - | - | - | - |"),
            }
        }
        md.push('\n');
    }
    if let Some(c) = a.paper.as_ref().and_then(|p| p.get("curation")).filter(|c| !c.is_null()) {
        let g =
            |k: &str| c.get(k).and_then(|v| v.as_f64()).map_or("-".into(), |x| format!("{x:.2}"));
        let r = |k: &str| {
            c.get(k).and_then(|v| v.as_array()).map_or("-".into(), |a| {
                let (x, y) = (a[0].as_u64().unwrap_or(0), a[1].as_u64().unwrap_or(0));
                frac(x, y)
            })
        };
        md.push_str(&format!(
            "| paper | {} | {} | {} | {} | {} |{}\n",
            g("raw"),
            g("matched"),
            g("verified"),
            r("wrong_removed"),
            r("correct_removed"),
            if relabels { " - | - | - |" } else { "" }
        ));
        if let Some(src) =
            a.paper.as_ref().and_then(|p| p.get("curation_source")).and_then(|s| s.as_str())
        {
            md.push_str(&format!("\nPaper: {src}.\n"));
        }
    }
    md
}

/// Where the panoramas have depth and poses: cross-view consistency and 3D mIoU per setting ×
/// map (docs/consensus.md, "Scoring in 3D"); nothing otherwise.
fn across_views(a: &Ablation, stages: &[&str]) -> String {
    if a.scores.iter().all(|x| x.miou_3d.is_none()) {
        return String::new();
    }
    let mut md = String::from("\n### Across views (consistency / 3D mIoU in %)\n\n| setting |");
    for st in stages {
        md.push_str(&format!(" {st} consistency | {st} 3D mIoU |"));
    }
    md.push_str("\n|---|");
    md.push_str(&"---|---|".repeat(stages.len()));
    md.push('\n');
    for s in &a.settings {
        md.push_str(&format!("| {} |", s.name));
        for st in stages {
            let x = a.scores.iter().find(|x| x.setting == s.name && x.stage == *st);
            let f = |v: Option<f64>| v.map_or("-".into(), pct);
            let (c, m) = x.map_or(("-".into(), "-".into()), |x| (f(x.consistency), f(x.miou_3d)));
            md.push_str(&format!(" {c} | {m} |"));
        }
        md.push('\n');
    }
    md
}
