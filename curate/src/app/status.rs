//! `curate status`: every item's stages judged by the same rule a run uses
//! ([`crate::freshness`]), with the configuration of the work directory's latest run.

use std::collections::BTreeMap;

use serde::Serialize;

use super::{AppError, out, print_json};
use crate::args::StatusRequest;
use crate::freshness::{ItemStates, State};
use crate::pipeline::plan;
use crate::stages::StageId;

#[derive(Serialize)]
struct ItemLine {
    item: String,
    stages: BTreeMap<StageId, State>,
}

#[derive(Serialize)]
struct FailureLine {
    item: String,
    stage: StageId,
    error: String,
}

#[derive(Serialize)]
struct Report {
    items: usize,
    stages: BTreeMap<StageId, BTreeMap<State, usize>>,
    failures: Vec<FailureLine>,
    damaged: Vec<FailureLine>,
    #[serde(skip_serializing_if = "Option::is_none")]
    per_item: Option<Vec<ItemLine>>,
}

/// Counts each stage's states over the work directory's items; exit 3 when any failed.
pub(super) fn status(req: &StatusRequest) -> Result<u8, AppError> {
    use rayon::prelude::*;
    let (work, config, check) = (&req.work, &req.config, req.check);
    let (list_items, json) = (req.items, req.json);
    let stages = plan(config, work)?;
    let items: Vec<ItemStates> = work
        .known_items()
        .into_par_iter()
        .map(|r| ItemStates::evaluate_with(&stages, work, r, check))
        .collect();
    let mut report = Report {
        items: items.len(),
        stages: BTreeMap::new(),
        failures: Vec::new(),
        damaged: Vec::new(),
        per_item: list_items.then(Vec::new),
    };
    for s in &stages {
        report.stages.insert(s.id(), State::ALL.iter().map(|&st| (st, 0)).collect());
    }
    for item in &items {
        let name = item.record.key().as_path();
        let mut line = BTreeMap::new();
        for (id, d) in &item.decisions {
            *report.stages.entry(*id).or_default().entry(d.state()).or_default() += 1;
            if let Some(e) = d.error() {
                let line = FailureLine { item: name.clone(), stage: *id, error: e.into() };
                match d.state() {
                    State::Damaged => report.damaged.push(line),
                    _ => report.failures.push(line),
                }
            }
            line.insert(*id, d.state());
        }
        if let Some(v) = &mut report.per_item {
            v.push(ItemLine { item: name, stages: line });
        }
    }
    let code = if report.failures.is_empty() { 0 } else { 3 };
    if json {
        print_json(&report)?;
        return Ok(code);
    }
    let header: Vec<String> = State::ALL.iter().map(|s| format!("{:>7}", s.name())).collect();
    let mut lines = vec![
        format!("{} item(s) in {}", report.items, work.root().display()),
        format!("  {:<8} {}", "stage", header.join(" ")),
    ];
    for (id, counts) in &report.stages {
        let cols: Vec<String> = State::ALL
            .iter()
            .map(|s| format!("{:>7}", counts.get(s).copied().unwrap_or(0)))
            .collect();
        lines.push(format!("  {:<8} {}", id.name(), cols.join(" ")));
    }
    if !report.failures.is_empty() {
        lines.push("failed:".into());
        for f in &report.failures {
            lines.push(format!("  {} [{}]: {}", f.item, f.stage, f.error));
        }
    }
    if !report.damaged.is_empty() {
        lines.push("damaged (the next run rebuilds them):".into());
        for f in &report.damaged {
            lines.push(format!("  {} [{}]: {}", f.item, f.stage, f.error));
        }
    }
    if let Some(per_item) = &report.per_item {
        lines.push("items:".into());
        for i in per_item {
            let cols: Vec<String> =
                i.stages.iter().map(|(id, st)| format!("{}={}", id.name(), st.name())).collect();
            lines.push(format!("  {} {}", i.item, cols.join(" ")));
        }
    }
    for l in lines {
        if !out(format_args!("{l}")) {
            break;
        }
    }
    Ok(code)
}
