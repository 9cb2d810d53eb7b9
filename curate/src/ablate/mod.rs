//! `curate ablate`: the paper's ablation tables in one command. Settings — the crop grids of
//! the appendix and any `--set key=a,b,c` sweep — each get a normal work directory under
//! `WORK/ablate/<setting>/`, sharing stage results by fingerprint (`runtime.share_dir`), so
//! SAM3 runs once per panorama for every grid. This module expands the settings, lays out
//! the tables (Markdown, JSON) and draws the plot; `app` runs and scores them.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::eval::VerifierStats;

mod plot;
mod tables;

pub use plot::plot;
pub use tables::{markdown, paper_figures};

/// The paper's eight crop grids (configs/ablation/grid_VxR.toml), embedded.
pub const GRIDS: [(&str, &str); 8] = [
    ("4x2", include_str!("../../../configs/ablation/grid_4x2.toml")),
    ("4x3", include_str!("../../../configs/ablation/grid_4x3.toml")),
    ("4x4", include_str!("../../../configs/ablation/grid_4x4.toml")),
    ("4x5", include_str!("../../../configs/ablation/grid_4x5.toml")),
    ("5x2", include_str!("../../../configs/ablation/grid_5x2.toml")),
    ("5x3", include_str!("../../../configs/ablation/grid_5x3.toml")),
    ("5x4", include_str!("../../../configs/ablation/grid_5x4.toml")),
    ("5x5", include_str!("../../../configs/ablation/grid_5x5.toml")),
];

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
    /// `raw`, `matched`, `verified` or `consensus`.
    pub stage: String,
    /// mIoU in [0, 1].
    pub miou: f64,
    /// mAcc in [0, 1].
    pub macc: f64,
    /// Images scored.
    pub images: usize,
    /// With the verified map: the verifier's removals.
    pub verifier: Option<VerifierStats>,
    /// Where panoramas have depth and poses: cross-view consistency in [0, 1].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub consistency: Option<f64>,
    /// Where panoramas have depth and poses: 3D mIoU in [0, 1].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub miou_3d: Option<f64>,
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

#[cfg(test)]
mod tests;
