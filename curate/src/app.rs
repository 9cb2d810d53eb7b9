//! Command implementations: each turns parsed arguments into work and an exit code.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::cli::{Cli, Command, ConfigArgs, RunArgs};
use crate::config::Config;
use crate::datasets::{Record, discover};
use crate::pipeline::{Mode, PlanError, plan};
use crate::progress::ProgressMode;
use crate::runner::{
    AbortFlag, Freshness, RunCtx, RunSummary, Selection, WorkDir, evaluate, known_items,
    latest_run, shard_of, write_run_record,
};
use crate::stages::StageId;

/// An error that ends a command, with its exit code.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// Usage or configuration error: nothing ran (exit 1).
    #[error("{0}")]
    Usage(String),
    /// Fatal runtime error (exit 2).
    #[error("{0}")]
    Fatal(String),
}

impl AppError {
    /// The process exit code.
    pub fn exit_code(&self) -> u8 {
        match self {
            AppError::Usage(_) => 1,
            AppError::Fatal(_) => 2,
        }
    }
}

impl From<PlanError> for AppError {
    fn from(e: PlanError) -> Self {
        match e {
            PlanError::Config(m) => AppError::Usage(m),
            PlanError::Fatal(m) => AppError::Fatal(m),
        }
    }
}

/// Runs a parsed command line; returns the exit code.
pub fn main(cli: Cli) -> Result<u8, AppError> {
    match cli.command {
        Command::Run { args, from, only } => {
            let from = from.map(|s| parse_stage(&s)).transpose()?;
            let only = only.map(|s| parse_stage(&s)).transpose()?;
            run(&args, Selection { from, only, force: args.force })
        }
        Command::Stage { stage, args } => {
            let only = Some(parse_stage(&stage)?);
            run(&args, Selection { from: None, only, force: args.force })
        }
        Command::Project { config, json, .. } => explain(&config, json),
        Command::Status { out, config, json } => status(&out, &config, json),
        Command::Datasets { input, dataset, json } => datasets(&input, dataset.as_deref(), json),
        Command::Audit { out, html, json } => {
            if json {
                let report = crate::audit::collect(&out, None)
                    .map_err(|e| AppError::Usage(e.to_string()))?;
                println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
            } else {
                let (page, report) = crate::audit::write(&out, html.as_deref())
                    .map_err(|e| AppError::Usage(e.to_string()))?;
                eprintln!(
                    "wrote {} ({} removed, {} unparsed, {} failed of {} verified masks)",
                    page.display(),
                    report.removed,
                    report.unparsed,
                    report.failed,
                    report.kept + report.removed + report.failed
                );
            }
            Ok(0)
        }
        Command::Eval { out, gt, dataset, classes, stage, gt_classes, config, json } => {
            let cfg = load_config(&config, &[])?;
            let vocab =
                crate::vocab::Vocabulary::load(&cfg.vocabulary.classes).map_err(AppError::Usage)?;
            let opts =
                crate::eval::EvalOptions { out, gt, dataset, classes, stage, gt_classes, vocab };
            let report =
                crate::eval::evaluate(&opts).map_err(|e| AppError::Usage(e.to_string()))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
            } else {
                print!("{}", crate::eval::table(&report));
            }
            Ok(0)
        }
        Command::Synth { out, scenes, panos, width, seed, format } => {
            let opts = crate::synth::SynthOptions { scenes, panos, width, seed, format };
            let n = crate::synth::write_dataset(&out, &opts)
                .map_err(|e| AppError::Fatal(e.to_string()))?;
            eprintln!("wrote {n} panoramas ({scenes} scenes) to {}", out.display());
            Ok(0)
        }
    }
}

fn parse_stage(name: &str) -> Result<StageId, AppError> {
    StageId::parse(name).ok_or_else(|| {
        AppError::Usage(format!(
            "unknown stage `{name}`; stages: {}",
            StageId::ALL.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
        ))
    })
}

fn load_config(args: &ConfigArgs, extra: &[String]) -> Result<Config, AppError> {
    let mut sets = args.sets.clone();
    sets.extend_from_slice(extra);
    Config::load(args.config.as_deref(), &sets).map_err(|e| AppError::Usage(e.to_string()))
}

fn parse_shard(s: &str) -> Result<(u32, u32), AppError> {
    let bad = || AppError::Usage(format!("--shard expects I/N with 0 ≤ I < N, got `{s}`"));
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: u32 = i.trim().parse().map_err(|_| bad())?;
    let n: u32 = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Selects records by filter, shard and limit, in discovery order.
fn select(
    records: Vec<Record>,
    args: &RunArgs,
    shard: (u32, u32),
) -> Result<Vec<Record>, AppError> {
    let filter = match &args.filter {
        Some(g) => Some(
            globset::Glob::new(g)
                .map_err(|e| AppError::Usage(format!("--filter `{g}`: {e}")))?
                .compile_matcher(),
        ),
        None => None,
    };
    let mut out: Vec<Record> = records
        .into_iter()
        .filter(|r| filter.as_ref().is_none_or(|f| f.is_match(r.key().as_path())))
        .filter(|r| shard.1 <= 1 || shard_of(r, shard.1) == shard.0)
        .collect();
    if let Some(n) = args.limit {
        out.truncate(n);
    }
    Ok(out)
}

fn run(args: &RunArgs, selection: Selection) -> Result<u8, AppError> {
    let extra: Vec<String> = if args.no_sam3 { vec!["sam3.enabled=false".into()] } else { vec![] };
    let config = load_config(&args.config, &extra)?;
    let shard = match &args.shard {
        Some(s) => parse_shard(s)?,
        None => {
            match crate::lock::shard_from_env(|k| std::env::var(k).ok()).map_err(AppError::Usage)? {
                Some((i, n, from)) => {
                    if !args.quiet {
                        eprintln!("shard {i}/{n} (from {from})");
                    }
                    (i, n)
                }
                None => (0, 1),
            }
        }
    };
    let disc = discover(&args.input, args.dataset.as_deref())
        .map_err(|e| AppError::Usage(e.to_string()))?;
    let records = select(disc.records, args, shard)?;
    if records.is_empty() && shard.1 > 1 && args.filter.is_none() && args.limit.is_none() {
        // More array tasks than items: an empty shard is not an error.
        if !args.quiet {
            eprintln!(
                "shard {}/{} of {} has no items; nothing to do",
                shard.0,
                shard.1,
                args.input.display()
            );
        }
        return Ok(0);
    }
    if records.is_empty() {
        return Err(AppError::Usage(format!(
            "no items left under {} after --filter/--shard/--limit",
            args.input.display()
        )));
    }
    let work = WorkDir::new(&args.out);
    // One process per shard: a second one on the same shard is refused before any work.
    let _lock = crate::lock::acquire(&args.out, shard.0, shard.1).map_err(AppError::Usage)?;
    // Fingerprints first; models are loaded below for the stages that have work.
    let (stages, not_built) = plan(&config, &Mode::Evaluate, &work)?;
    if let Some(only) = selection.only
        && !stages.iter().any(|s| s.stage.id() == only)
    {
        return Err(AppError::Usage(if not_built.contains(&only) {
            format!("stage `{only}` is not built in this version of curate")
        } else {
            format!("stage `{only}` is disabled by the configuration")
        }));
    }
    let jobs = args.jobs.unwrap_or(config.runtime.jobs as usize);
    let jobs = if jobs == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        jobs
    };
    let progress = if args.quiet {
        ProgressMode::Quiet
    } else if args.log {
        ProgressMode::Log
    } else {
        ProgressMode::Auto
    };
    let mut ctx = RunCtx {
        config: &config,
        work: WorkDir::new(&args.out),
        stages,
        selection,
        progress,
        jobs,
    };
    let started_ms = crate::timefmt::now_unix_ms();
    let mut triage = crate::runner::triage(&ctx, &records);
    let needed: BTreeSet<StageId> = triage.iter().flat_map(|t| t.work.iter().copied()).collect();
    if !needed.is_empty() {
        // Every model (and the VLM server) a stage with work needs, checked before any work.
        ctx.stages = plan(&config, &Mode::Load(needed), &work)?.0;
    }
    let (todo, done): (Vec<usize>, Vec<usize>) =
        (0..records.len()).partition(|&i| !triage[i].work.is_empty());
    let todo_records: Vec<Record> = todo.iter().map(|&i| records[i].clone()).collect();
    let mut summary = RunSummary {
        tool_version: crate::store::TOOL_VERSION.into(),
        started: crate::timefmt::iso_utc(started_ms),
        input: args.input.clone(),
        args: std::env::args().collect(),
        config: config.to_toml(),
        items: records.len(),
        shard: [shard.0, shard.1],
        stages: ctx
            .stages
            .iter()
            .map(|s| s.stage.id())
            .filter(|&id| ctx.selection.selected(id))
            .collect(),
        not_built: not_built.clone(),
        ..Default::default()
    };
    let names: Vec<&str> = summary.stages.iter().map(|s| s.name()).collect();
    if !args.quiet {
        eprintln!(
            "curate {}: {} item(s), stages: {}",
            crate::store::TOOL_VERSION,
            records.len(),
            names.join(" → ")
        );
        if !not_built.is_empty() {
            let nb: Vec<&str> = not_built.iter().map(|s| s.name()).collect();
            eprintln!("not built in this version (not run): {}", nb.join(", "));
        }
        if !done.is_empty() {
            eprintln!("{} item(s) already done, {} to process", done.len(), todo.len());
        }
    }
    let abort = AbortFlag::default();
    let ran = crate::runner::run(&ctx, &todo_records, &mut summary, &abort);
    summary.already_done = done.len();
    let mut fresh: Vec<Option<BTreeMap<StageId, String>>> = vec![None; records.len()];
    for (&i, f) in todo.iter().zip(ran) {
        fresh[i] = f;
    }
    for &i in &done {
        for ps in &ctx.stages {
            if ctx.selection.selected(ps.stage.id()) {
                summary.totals.entry(ps.stage.id()).or_default().skipped += 1;
            }
        }
        fresh[i] = Some(std::mem::take(&mut triage[i].fresh));
    }
    if summary.stages.contains(&StageId::Export) {
        finalize_labels(&ctx, &config, &mut summary, &records, &fresh)?;
    }
    let record = write_run_record(&ctx.work, &summary, started_ms)
        .map_err(|e| AppError::Fatal(e.to_string()))?;
    if !args.quiet {
        print_summary(&summary, &record);
    }
    Ok(summary.exit_code())
}

/// Rewrites `labels/classes.json` and `labels/manifest.jsonl` over every item of the work
/// directory whose export is fresh under this configuration (not only this run's items, so
/// filtered and sharded runs add up). This run's items are not evaluated again: `fresh`
/// holds what the run found (per record, `None` where it cannot tell).
fn finalize_labels(
    ctx: &RunCtx<'_>,
    config: &Config,
    summary: &mut RunSummary,
    records: &[Record],
    fresh: &[Option<BTreeMap<StageId, String>>],
) -> Result<(), AppError> {
    use rayon::prelude::*;
    let vocab =
        crate::vocab::Vocabulary::load(&config.vocabulary.classes).map_err(AppError::Usage)?;
    let mine: HashMap<PathBuf, (&Record, &BTreeMap<StageId, String>)> = records
        .iter()
        .zip(fresh)
        .filter_map(|(r, f)| f.as_ref().map(|f| (ctx.work.item_dir(&r.key()), (r, f))))
        .collect();
    let items: Vec<(Record, BTreeMap<String, String>)> = crate::runner::item_dirs(&ctx.work)
        .par_iter()
        .filter_map(|dir| {
            let (record, fps) = match mine.get(dir) {
                Some((r, f)) => ((*r).clone(), (*f).clone()),
                None => {
                    let r = crate::runner::read_item(dir)?;
                    let f = evaluate(ctx, &r)
                        .into_iter()
                        .filter_map(|(id, f)| match f {
                            Freshness::Fresh(fp) => Some((id, fp)),
                            _ => None,
                        })
                        .collect::<BTreeMap<_, _>>();
                    (r, f)
                }
            };
            fps.contains_key(&StageId::Export).then(|| {
                (record, fps.into_iter().map(|(id, fp)| (id.name().to_string(), fp)).collect())
            })
        })
        .collect();
    let written = crate::lock::with_manifest_lock(ctx.work.root(), || {
        crate::stages::export::write_manifest(ctx.work.root(), &vocab, &items)
    })
    .map_err(AppError::Fatal)?;
    let n = written.map_err(|e| {
        let fatal = AppError::Fatal(format!("writing labels/manifest.jsonl: {e}"));
        summary.fatal.get_or_insert_with(|| fatal.to_string());
        fatal
    })?;
    summary
        .totals
        .entry(StageId::Export)
        .or_default()
        .stats
        .insert("manifest_lines".into(), n as f64);
    Ok(())
}

fn print_summary(summary: &RunSummary, record: &Path) {
    let mut err = std::io::stderr().lock();
    for (stage, t) in &summary.totals {
        let _ = writeln!(
            err,
            "  {:<8} ran {:>5}  fresh {:>5}  failed {:>4}  blocked {:>4}{}",
            stage.name(),
            t.ran,
            t.skipped,
            t.failed,
            t.blocked,
            if t.aborted > 0 { format!("  not reached {}", t.aborted) } else { String::new() }
        );
    }
    if !summary.failures.is_empty() {
        let _ = writeln!(err, "{} item(s) failed:", summary.failures.len());
        for f in &summary.failures {
            let _ = writeln!(err, "  {} [{}]: {}", f.item, f.stage, f.error);
        }
    }
    if let Some(fatal) = &summary.fatal {
        let _ = writeln!(err, "stopped: {fatal}");
    }
    let _ = writeln!(err, "run record: {}", record.display());
}

fn explain(args: &ConfigArgs, json: bool) -> Result<u8, AppError> {
    let config = load_config(args, &[])?;
    let grid = projection::CropGrid::new(config.projection.grid_spec())
        .map_err(|e| AppError::Usage(e.to_string()))?;
    let erp = projection::Erp::new(config.erp.width).map_err(|e| AppError::Usage(e.to_string()))?;
    let cov = projection::SplatMap::new(&grid, erp).coverage();
    let spec = grid.spec();
    let derived = config.projection.fov_deg.is_none();
    if json {
        let v = serde_json::json!({
            "erp": {"width": erp.width(), "height": erp.height()},
            "views": spec.views, "rows": spec.rows,
            "crop": {"width": spec.crop_width, "height": spec.crop_height},
            "view": {"width": spec.crop_width, "height": spec.view_height()},
            "focal_px": grid.focal(),
            "focal_source": if derived { "overlap_h" } else { "fov_deg" },
            "hfov_deg": grid.hfov().to_degrees(),
            "view_vfov_deg": grid.view_vfov().to_degrees(),
            "crop_vfov_deg": grid.crop_vfov().to_degrees(),
            "overlap_h_px": grid.achieved_overlap_h(),
            "coverage": {
                "pixel_fraction": cov.pixel_fraction,
                "solid_angle_fraction": cov.solid_angle_fraction,
                "full_rows_lat_deg": [cov.full_rows_down_to.to_degrees(), cov.full_rows_up_to.to_degrees()],
                "overlap_fraction": cov.overlap_fraction,
            },
            "crops": crate::stages::project::ProjectStage::new(&config).map_err(AppError::Usage)?.cameras().crops,
        });
        println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
        return Ok(0);
    }
    println!("ERP working size     {}x{}", erp.width(), erp.height());
    println!(
        "grid                 {} views x {} rows = {} crops of {}x{} px",
        spec.views,
        spec.rows,
        spec.views * spec.rows,
        spec.crop_width,
        spec.crop_height
    );
    println!(
        "view                 {}x{} px (rows·c_h − (rows−1)·o_v), yaw step {:.1}°",
        spec.crop_width,
        spec.view_height(),
        360.0 / spec.views as f64
    );
    println!(
        "focal length f       {:.3} px ({})",
        grid.focal(),
        if derived {
            format!("derived from overlap_h = {} px", spec.overlap_h)
        } else {
            "from fov_deg".into()
        }
    );
    println!("horizontal FOV       {:.2}°", grid.hfov().to_degrees());
    println!(
        "vertical FOV         {:.2}° per view, {:.2}° per crop",
        grid.view_vfov().to_degrees(),
        grid.crop_vfov().to_degrees()
    );
    println!("overlap on horizon   {:.2} px between neighbouring views", grid.achieved_overlap_h());
    println!(
        "coverage             {:.1}% of ERP pixels, {:.1}% of the sphere; every longitude seen between {:.1}° and {:.1}° latitude",
        100.0 * cov.pixel_fraction,
        100.0 * cov.solid_angle_fraction,
        cov.full_rows_down_to.to_degrees(),
        cov.full_rows_up_to.to_degrees()
    );
    println!("seen by ≥ 2 crops    {:.1}% of ERP pixels", 100.0 * cov.overlap_fraction);
    println!("crops (index view row: yaw, cy):");
    for c in grid.crops() {
        println!(
            "  {:02} {} {}: yaw {:6.1}°, cy {:7.1}",
            c.index,
            c.view,
            c.row,
            c.yaw.to_degrees(),
            c.cy
        );
    }
    Ok(0)
}

fn status(out: &Path, args: &ConfigArgs, json: bool) -> Result<u8, AppError> {
    let work = WorkDir::new(out);
    if !work.items_root().is_dir() {
        return Err(AppError::Usage(format!(
            "{} has no work/ folder: nothing has run there yet",
            out.display()
        )));
    }
    let last = latest_run(&work);
    // Judge freshness against the latest run's effective config unless one is given.
    let config = if args.config.is_some() || !args.sets.is_empty() {
        load_config(args, &[])?
    } else if let Some(cfg) = last.as_ref().map(|l| l.config.clone()) {
        let dir = tempfile_in(out)?;
        let path = dir.join("effective.toml");
        std::fs::write(&path, cfg).map_err(|e| AppError::Fatal(e.to_string()))?;
        let c = Config::load(Some(&path), &[]).map_err(|e| AppError::Usage(e.to_string()));
        let _ = std::fs::remove_dir_all(&dir);
        c?
    } else {
        Config::default()
    };
    let (stages, _) = plan(&config, &Mode::Evaluate, &work)?;
    let items = known_items(&work);
    let ctx = RunCtx {
        config: &config,
        work: work.clone(),
        stages,
        selection: Selection::default(),
        progress: ProgressMode::Quiet,
        jobs: 1,
    };
    let mut counts: BTreeMap<StageId, [usize; 5]> = BTreeMap::new();
    let mut failed: Vec<(String, StageId, String)> = Vec::new();
    for r in &items {
        for (id, f) in evaluate(&ctx, r) {
            let c = counts.entry(id).or_default();
            match f {
                Freshness::Fresh(_) => c[0] += 1,
                Freshness::Stale => c[1] += 1,
                Freshness::Failed(e) => {
                    c[2] += 1;
                    failed.push((r.key().as_path(), id, e));
                }
                Freshness::Missing => c[3] += 1,
                Freshness::Blocked(_) => c[4] += 1,
            }
        }
    }
    if json {
        let stages: BTreeMap<&str, serde_json::Value> = counts
            .iter()
            .map(|(id, c)| {
                (id.name(), serde_json::json!({"done": c[0], "stale": c[1], "failed": c[2], "missing": c[3], "blocked": c[4]}))
            })
            .collect();
        let failures: Vec<serde_json::Value> = failed
            .iter()
            .map(|(i, s, e)| serde_json::json!({"item": i, "stage": s.name(), "error": e}))
            .collect();
        let v = serde_json::json!({"items": items.len(), "stages": stages, "failures": failures});
        println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        println!("{} item(s) in {}", items.len(), out.display());
        println!(
            "  {:<8} {:>7} {:>7} {:>7} {:>7} {:>7}",
            "stage", "done", "stale", "failed", "missing", "blocked"
        );
        for (id, c) in &counts {
            println!(
                "  {:<8} {:>7} {:>7} {:>7} {:>7} {:>7}",
                id.name(),
                c[0],
                c[1],
                c[2],
                c[3],
                c[4]
            );
        }
        if !failed.is_empty() {
            println!("failed:");
            for (i, s, e) in &failed {
                println!("  {i} [{}]: {e}", s.name());
            }
        }
        if let Some(l) = &last
            && !l.not_built.is_empty()
        {
            let nb: Vec<&str> = l.not_built.iter().map(|s| s.name()).collect();
            println!("not built in this version: {}", nb.join(", "));
        }
    }
    Ok(if failed.is_empty() { 0 } else { 3 })
}

fn tempfile_in(out: &Path) -> Result<std::path::PathBuf, AppError> {
    let dir = out.join("cache").join(format!(".status-{}", std::process::id()));
    std::fs::create_dir_all(&dir)
        .map_err(|e| AppError::Fatal(format!("creating {}: {e}", dir.display())))?;
    Ok(dir)
}

fn datasets(input: &Path, dataset: Option<&str>, json: bool) -> Result<u8, AppError> {
    let disc = discover(input, dataset).map_err(|e| AppError::Usage(e.to_string()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&disc).unwrap_or_default());
        return Ok(0);
    }
    println!("{}:", input.display());
    for f in &disc.found {
        println!(
            "  {:<13} {:>6} panorama(s) in {:>4} scene(s), {:>6} with ground truth",
            f.dataset, f.images, f.scenes, f.with_gt
        );
        println!("                because: {}", f.signature);
    }
    let mut per_scene: BTreeMap<(String, String), usize> = BTreeMap::new();
    for r in &disc.records {
        *per_scene.entry((r.dataset.clone(), r.scene_id.clone())).or_default() += 1;
    }
    for ((d, s), n) in per_scene.iter().take(20) {
        println!("    {d}/{s}: {n}");
    }
    if per_scene.len() > 20 {
        println!("    … and {} more scenes", per_scene.len() - 20);
    }
    if !disc.skipped.is_empty() {
        println!("  skipped {} file(s):", disc.skipped.len());
        for s in disc.skipped.iter().take(20) {
            println!("    {}: {}", s.path.display(), s.reason);
        }
        if disc.skipped.len() > 20 {
            println!("    … and {} more", disc.skipped.len() - 20);
        }
    }
    Ok(0)
}
