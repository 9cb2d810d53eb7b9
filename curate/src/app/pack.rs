//! `curate pack`: a training dataset (or an annotation tool's project) from the fresh
//! labels of a work directory.

use std::collections::BTreeMap;

use super::{AppError, print_json};
use crate::args::PackRequest;

/// Writes the pack and says what went into each split.
pub(super) fn pack(req: &PackRequest) -> Result<u8, AppError> {
    let opts = &req.options;
    let report = crate::pack::pack(&req.work, &req.config, opts)?;
    if req.json {
        print_json(&report)?;
        return Ok(0);
    }
    let n = |m: &BTreeMap<&str, usize>, k: &str| m.get(k).copied().unwrap_or(0);
    let left: usize = report.left_out.values().sum();
    crate::say!(
        "wrote {} ({}, {} labels): train {} panoramas / {} scenes, val {} / {}{}",
        report.to.display(),
        opts.format.name(),
        report.label_source,
        n(&report.items, "train"),
        n(&report.scenes, "train"),
        n(&report.items, "val"),
        n(&report.scenes, "val"),
        if left == 0 {
            String::new()
        } else {
            let why: Vec<String> =
                report.left_out.iter().map(|(k, c)| format!("{c} × {k}")).collect();
            format!("; left out {left} (map not fresh: {})", why.join(", "))
        }
    );
    if !report.shards.is_empty() {
        let list: Vec<String> = report.shards.iter().map(|(k, n)| format!("{k} {n}")).collect();
        crate::say!("parquet shards: {}", list.join(", "));
    }
    if report.point_clouds + report.point_clouds_missing > 0 {
        crate::say!(
            "scene point clouds: {} packed under scenes/{}",
            report.point_clouds,
            if report.point_clouds_missing == 0 {
                String::new()
            } else {
                format!(
                    "; {} scene(s) without a current one (rerun `curate run` to write them)",
                    report.point_clouds_missing
                )
            }
        );
    }
    if let Some(note) = &report.confirm {
        crate::say!("{note}");
    }
    Ok(0)
}
