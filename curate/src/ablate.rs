//! `curate ablate`: the paper's ablation tables in one command. Settings — the crop grids of
//! the appendix and any `--set key=a,b,c` sweep — each get a normal work directory under
//! `WORK/ablate/<setting>/`, sharing stage results by fingerprint (`runtime.share_dir`), so
//! SAM3 runs once per panorama for every grid. This module expands the settings, lays out
//! the tables (Markdown, JSON) and draws the plot; `app` runs and scores them.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::eval::VerifierStats;

/// The paper's eight crop grids (configs/ablation/grid_VxR.toml), embedded.
pub const GRIDS: [(&str, &str); 8] = [
    ("4x2", include_str!("../../configs/ablation/grid_4x2.toml")),
    ("4x3", include_str!("../../configs/ablation/grid_4x3.toml")),
    ("4x4", include_str!("../../configs/ablation/grid_4x4.toml")),
    ("4x5", include_str!("../../configs/ablation/grid_4x5.toml")),
    ("5x2", include_str!("../../configs/ablation/grid_5x2.toml")),
    ("5x3", include_str!("../../configs/ablation/grid_5x3.toml")),
    ("5x4", include_str!("../../configs/ablation/grid_5x4.toml")),
    ("5x5", include_str!("../../configs/ablation/grid_5x5.toml")),
];

const PAPER: &str = include_str!("../../configs/paper_figures.toml");

/// Why the settings cannot be made.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct AblateError(pub String);

/// One setting of the ablation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Setting {
    /// Folder name: `grid_5x3`, `grid_5x3+match.iou_threshold=0.6`.
    pub name: String,
    /// The grid (`5x3`), when grids are ablated.
    pub grid: Option<String>,
    /// Crops of the grid (views × rows).
    pub crops: Option<u32>,
    /// The `--set` values of this setting (grid keys, then the swept values).
    pub sets: Vec<String>,
    /// The swept values alone (`match.iou_threshold=0.6`), for the tables.
    pub swept: Vec<String>,
}

fn grid_sets(name: &str) -> Result<(Vec<String>, u32), AblateError> {
    let (_, text) = GRIDS.iter().find(|(g, _)| *g == name).ok_or_else(|| {
        AblateError(format!("--grids: no grid `{name}`; the paper's are {}", grid_names()))
    })?;
    let table: toml::Table = text.parse().map_err(|e| AblateError(format!("grid {name}: {e}")))?;
    let proj = table
        .get("projection")
        .and_then(|v| v.as_table())
        .ok_or_else(|| AblateError(format!("grid {name}: no [projection]")))?;
    let sets = proj.iter().map(|(k, v)| format!("projection.{k}={v}")).collect();
    let n = |k: &str| proj.get(k).and_then(|v| v.as_integer()).unwrap_or(0) as u32;
    Ok((sets, n("views") * n("rows")))
}

fn grid_names() -> String {
    GRIDS.iter().map(|(g, _)| *g).collect::<Vec<_>>().join(", ")
}

/// Splits `v` at the commas outside quotes and brackets: `0.5,0.6` → two parts,
/// `"a, b","c"` → two quoted parts, `["cuda", "cpu"]` → one.
fn split_values(v: &str) -> Vec<String> {
    let (mut parts, mut cur, mut depth, mut quote) = (Vec::new(), String::new(), 0i32, None);
    for c in v.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') => quote = Some(c),
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            (None, ',') if depth == 0 => {
                parts.push(std::mem::take(&mut cur).trim().to_string());
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    parts.push(cur.trim().to_string());
    parts.into_iter().filter(|p| !p.is_empty()).collect()
}

/// Splits `--set` values into those for every setting and the sweeps (`key=a,b,c` whose
/// value is not one TOML value: each comma-separated part is a setting; quote a part that
/// holds a comma, `--set 'verify.prompt="Is this a {lbl}?","A {lbl}, or not?"'`).
/// `--set`s for every setting, and the sweeps: (key, its values).
pub type Sweeps = (Vec<String>, Vec<(String, Vec<String>)>);

pub fn sweeps(sets: &[String]) -> Result<Sweeps, AblateError> {
    let (mut fixed, mut swept) = (Vec::new(), Vec::new());
    for s in sets {
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| AblateError(format!("--set expects key=value, got `{s}`")))?;
        let one_value = format!("v = {v}").parse::<toml::Table>().is_ok();
        let parts = split_values(v);
        if one_value || parts.len() < 2 {
            fixed.push(s.clone());
        } else {
            swept.push((k.trim().to_string(), parts));
        }
    }
    Ok((fixed, swept))
}

/// A swept value as it appears in a setting's name: itself when short, else its position.
fn value_label(key: &str, values: &[String], i: usize) -> String {
    let v = values[i].trim_matches(|c| c == '"' || c == '\'');
    if v.len() <= 24 { format!("{key}={v}") } else { format!("{key}#{}", i + 1) }
}

/// The settings: every grid of `grids` (`all`, `5x3,4x2`; all eight when neither grids nor a
/// sweep is given) times every combination of the sweeps, each with the fixed `--set`s
/// after its own.
pub fn settings(grids: Option<&str>, sets: &[String]) -> Result<Vec<Setting>, AblateError> {
    let (fixed, swept) = sweeps(sets)?;
    let names: Vec<String> = match grids {
        // Neither grids nor a sweep: the paper's crop-grid ablation.
        None if swept.is_empty() => GRIDS.iter().map(|(g, _)| g.to_string()).collect(),
        None => Vec::new(),
        Some("all") => GRIDS.iter().map(|(g, _)| g.to_string()).collect(),
        Some(list) => {
            list.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect()
        }
    };
    // Each combination: the `--set`s and the name parts of its swept values.
    let mut combos: Vec<(Vec<String>, Vec<String>)> = vec![(Vec::new(), Vec::new())];
    for (k, values) in &swept {
        combos = combos
            .into_iter()
            .flat_map(|(sets, names)| {
                (0..values.len()).map(move |i| {
                    let mut sets = sets.clone();
                    sets.push(format!("{k}={}", values[i]));
                    let mut names = names.clone();
                    names.push(value_label(k, values, i));
                    (sets, names)
                })
            })
            .collect();
    }
    let grid_list: Vec<Option<String>> =
        if names.is_empty() { vec![None] } else { names.into_iter().map(Some).collect() };
    let mut out = Vec::new();
    for g in &grid_list {
        for (combo, labels) in &combos {
            let (mut sets, crops) = match g {
                Some(g) => {
                    let (s, n) = grid_sets(g)?;
                    (s, Some(n))
                }
                None => (Vec::new(), None),
            };
            sets.extend(combo.iter().cloned());
            sets.extend(fixed.iter().cloned());
            let mut name: Vec<String> = g.iter().map(|g| format!("grid_{g}")).collect();
            name.extend(labels.iter().cloned());
            let name = if name.is_empty() { "default".to_string() } else { name.join("+") };
            out.push(Setting {
                name: crate::store::sanitize_component(&name),
                grid: g.clone(),
                crops,
                sets,
                swept: combo.clone(),
            });
        }
    }
    Ok(out)
}

/// One stage of one setting, scored.
#[derive(Debug, Clone, Serialize)]
pub struct Score {
    /// Setting name.
    pub setting: String,
    /// `raw`, `matched` or `verified`.
    pub stage: String,
    /// mIoU in [0, 1].
    pub miou: f64,
    /// mAcc in [0, 1].
    pub macc: f64,
    /// Images scored.
    pub images: usize,
    /// With the verified map: the verifier's removals.
    pub verifier: Option<VerifierStats>,
}

/// Resource figures of a setting's runs (from their run records).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Work {
    /// Per stage: items run.
    pub ran: BTreeMap<String, usize>,
    /// Per stage: items taken from the shared store.
    pub reused: BTreeMap<String, usize>,
}

/// The result (`--json`).
#[derive(Debug, Clone, Serialize)]
pub struct Ablation {
    /// Class space.
    pub dataset: String,
    /// Class subset.
    pub classes: String,
    /// The settings, in order.
    pub settings: Vec<Setting>,
    /// Every score.
    pub scores: Vec<Score>,
    /// What each setting's runs computed and reused (this invocation's runs).
    pub work: BTreeMap<String, Work>,
    /// The paper's figures for this dataset, when it reports it.
    pub paper: Option<serde_json::Value>,
}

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
    let stages = ["raw", "matched", "verified"];
    let score = |s: &str, st: &str| a.scores.iter().find(|x| x.setting == s && x.stage == st);
    let paper_grid = |g: &Option<String>| -> Option<[f64; 2]> {
        let p = a.paper.as_ref()?;
        let v = p.get("crop_grid")?.get(g.as_ref()?)?;
        Some([v.get(0)?.as_f64()?, v.get(1)?.as_f64()?])
    };
    let has_grids = a.settings.iter().any(|s| s.grid.is_some());
    let mut md =
        format!("### Settings ({}, classes {}; mIoU / mAcc in %)\n\n", a.dataset, a.classes);
    md.push_str("| setting | crops |");
    for st in stages {
        md.push_str(&format!(" {st} mIoU | {st} mAcc |"));
    }
    if has_grids && a.paper.is_some() {
        md.push_str(" paper raw mIoU | paper raw mAcc |");
    }
    md.push('\n');
    md.push_str("|---|---|");
    for _ in stages {
        md.push_str("---|---|");
    }
    if has_grids && a.paper.is_some() {
        md.push_str("---|---|");
    }
    md.push('\n');
    for s in &a.settings {
        md.push_str(&format!("| {} | {} |", s.name, s.crops.map_or("-".into(), |c| c.to_string())));
        for st in stages {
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

/// A font for the plot's text: DejaVu Sans or Liberation Sans from the system (Debian's
/// fonts-dejavu-core / fonts-liberation); `None` draws without text.
fn font() -> Option<&'static [u8]> {
    for p in [
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
        "/usr/share/fonts/TTF/DejaVuSans.ttf",
    ] {
        if let Ok(b) = std::fs::read(p) {
            // Registered once per process; plotters keeps fonts for the whole run.
            return Some(Box::leak(b.into_boxed_slice()));
        }
    }
    None
}

/// mIoU against the number of crops per grid, one line per stage, as a PNG. Without grids
/// (a sweep only) the x axis is the setting's position. Returns whether text could be drawn.
pub fn plot(a: &Ablation, path: &Path) -> Result<bool, AblateError> {
    use plotters::prelude::*;
    let fail = |e: String| AblateError(format!("drawing {}: {e}", path.display()));
    static FONT: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let with_text = *FONT.get_or_init(|| {
        font().is_some_and(|b| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, b).is_ok()
        })
    });
    let x_of = |s: &Setting, i: usize| s.crops.map_or(i as f64 + 1.0, f64::from);
    let xs: Vec<f64> = a.settings.iter().enumerate().map(|(i, s)| x_of(s, i)).collect();
    let (x0, x1) = xs.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    let ys: Vec<f64> = a.scores.iter().map(|s| 100.0 * s.miou).collect();
    let (y0, y1) = ys.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &y| (lo.min(y), hi.max(y)));
    let (y0, y1) =
        if ys.is_empty() { (0.0, 100.0) } else { ((y0 - 5.0).max(0.0), (y1 + 5.0).min(100.0)) };
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20);
    if with_text {
        builder
            .caption(format!("curate ablate: {} ({})", a.dataset, a.classes), ("sans-serif", 22))
            .x_label_area_size(45)
            .y_label_area_size(55);
    }
    let mut chart = builder
        .build_cartesian_2d((x0 - 1.0)..(x1 + 1.0), y0..y1)
        .map_err(|e| fail(e.to_string()))?;
    if with_text {
        chart
            .configure_mesh()
            .x_desc(if a.settings.iter().any(|s| s.crops.is_some()) {
                "crops per panorama (views × rows)"
            } else {
                "setting"
            })
            .y_desc("2D mIoU (%)")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .draw()
            .map_err(|e| fail(e.to_string()))?;
    } else {
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_y_mesh()
            .draw()
            .map_err(|e| fail(e.to_string()))?;
    }
    for (stage, color) in [
        ("raw", RGBColor(200, 120, 0)),
        ("matched", RGBColor(30, 110, 200)),
        ("verified", RGBColor(30, 160, 60)),
    ] {
        // One line per number of views (the paper's table has a row per V): 4x5 and 5x4
        // share an x but not a line. Dashed: the smaller V.
        let views =
            |s: &Setting| s.grid.as_deref().and_then(|g| g.split('x').next()?.parse::<u32>().ok());
        let mut families: BTreeMap<Option<u32>, Vec<(f64, f64)>> = BTreeMap::new();
        for (i, s) in a.settings.iter().enumerate() {
            if let Some(x) = a.scores.iter().find(|x| x.setting == s.name && x.stage == stage) {
                families.entry(views(s)).or_default().push((x_of(s, i), 100.0 * x.miou));
            }
        }
        let n_families = families.len();
        let mut pts = Vec::new();
        for (k, (v, mut line)) in families.into_iter().enumerate() {
            line.sort_by(|p, q| p.0.total_cmp(&q.0));
            let dashed = n_families > 1 && k + 1 < n_families;
            let style = color.stroke_width(2);
            let series = if dashed {
                chart.draw_series(DashedLineSeries::new(line.clone(), 8, 5, style))
            } else {
                chart.draw_series(LineSeries::new(line.clone(), style))
            }
            .map_err(|e| fail(e.to_string()))?;
            if with_text {
                let label = match v {
                    Some(v) if n_families > 1 => format!("{stage}, {v} views"),
                    _ => stage.to_string(),
                };
                series.label(label).legend(move |(x, y)| {
                    if dashed {
                        PathElement::new(vec![(x, y), (x + 8, y)], style)
                    } else {
                        PathElement::new(vec![(x, y), (x + 20, y)], style)
                    }
                });
            }
            pts.extend(line);
        }
        if pts.is_empty() {
            continue;
        }
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
            .map_err(|e| fail(e.to_string()))?;
        // Each point of the first line drawn gets its grid's name (4x5 and 5x4 share an x).
        if with_text && stage == "raw" {
            let mut seen: BTreeMap<u64, i32> = BTreeMap::new();
            let labels: Vec<((f64, f64), String, i32)> = a
                .settings
                .iter()
                .enumerate()
                .filter_map(|(i, s)| {
                    let x = a.scores.iter().find(|x| x.setting == s.name && x.stage == stage)?;
                    let n = seen.entry(x_of(s, i).to_bits()).or_default();
                    *n += 1;
                    let name = s.grid.clone().unwrap_or_else(|| s.name.clone());
                    Some(((x_of(s, i), 100.0 * x.miou), name, *n))
                })
                .collect();
            chart
                .draw_series(labels.into_iter().map(|(p, name, n)| {
                    EmptyElement::at(p) + Text::new(name, (6, 4 + 14 * (n - 1)), ("sans-serif", 13))
                }))
                .map_err(|e| fail(e.to_string()))?;
        }
    }
    if with_text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| fail(e.to_string()))?;
    }
    root.present().map_err(|e| fail(e.to_string()))?;
    Ok(with_text)
}

#[cfg(test)]
mod tests {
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
}
