//! Command-line definitions (README, "Using it").

use std::path::PathBuf;
use std::str::FromStr;

use clap::{Args, Parser, Subcommand};

use crate::pack::{ImageMode, PackFormat, PackOptions};
use crate::stages::StageId;
use crate::stages::export::LabelSource;

/// Turns folders of indoor 360° panoramas into semantic pseudo-labels.
#[derive(Debug, Parser)]
#[command(name = "curate", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// Options shared by commands that read a configuration.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// TOML configuration file (defaults: the paper's settings).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override any config key, e.g. `--set match.iou_threshold=0.6` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// The work directory a command reads: `status`, `audit`, `eval`, `pack`, `review`.
#[derive(Debug, Clone, Args)]
pub struct WorkDirArgs {
    /// Work directory.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// The ground truth to score against and the class space to score in: `eval`, `ablate`.
#[derive(Debug, Clone, Args)]
pub struct GroundTruthArgs {
    /// Ground-truth root (a dataset folder with labels).
    #[arg(long, value_name = "DIR")]
    pub gt: PathBuf,
    /// Class space: synth, stanford2d3d, matterport3d, tof360, or a mapping TOML file.
    #[arg(long, value_name = "NAME")]
    pub dataset: String,
    /// All classes, or a named subset of the mapping (shared7, shared9).
    #[arg(long, default_value = "all")]
    pub classes: String,
    /// Class table of a plain-folder ground truth: one name per label value, `<void>` = ignore.
    #[arg(long, value_name = "FILE")]
    pub gt_classes: Option<PathBuf>,
}

/// The input of `run`, `stage` and `datasets`: the folder, and the adapter that reads it.
#[derive(Debug, Clone, Args)]
pub struct InputArgs {
    /// Input folder: a dataset root or a folder of equirectangular images.
    #[arg(long, value_name = "DIR")]
    pub input: PathBuf,
    /// Use this dataset adapter instead of detecting one.
    #[arg(long, value_name = "NAME")]
    pub dataset: Option<String>,
}

/// Options of `ablate`.
#[derive(Debug, Args)]
pub struct AblateArgs {
    /// Input folder (as for `run`).
    #[arg(long, value_name = "DIR")]
    pub input: PathBuf,
    #[command(flatten)]
    pub truth: GroundTruthArgs,
    /// Folder for the ablation (the settings go to OUT/ablate/<setting>/).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Crop grids: `all` (the paper's eight), or a list such as `5x3,4x2`. Default: all
    /// eight, unless a swept `--set` is given (then the configuration's own grid).
    #[arg(long, value_name = "GRIDS")]
    pub grids: Option<String>,
    /// Leave the verifier out (no VLM server needed; no `verified` column).
    #[arg(long)]
    pub no_verify: bool,
    /// `--config` for every setting; `--set key=value` for every setting, and
    /// `--set key=a,b,c` a sweep: one setting per value.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Images processed in parallel (default: number of CPUs).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub jobs: Option<u32>,
    /// No progress output from the runs.
    #[arg(long)]
    pub quiet: bool,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
}

/// Options of `run` and `stage`.
#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub source: InputArgs,
    /// Work directory for artifacts, labels, audit and run records.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Rerun even stages that are fresh.
    #[arg(long)]
    pub force: bool,
    /// Check finished stages' artifacts against their recorded content hashes, not only
    /// their sizes (reads every artifact); damaged ones are rebuilt.
    #[arg(long)]
    pub verify_artifacts: bool,
    /// Process only shard I of N (stable hash of dataset/scene/image), e.g. `--shard 0/3`.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Process at most N items (after filter and shard).
    #[arg(long, value_name = "N")]
    pub limit: Option<usize>,
    /// Only items whose `dataset/scene/image` matches this glob.
    #[arg(long, value_name = "GLOB")]
    pub filter: Option<String>,
    /// Skip SAM3 and export the raw splatted PanSt3R labels (the paper's "PanSt3R raw").
    #[arg(long)]
    pub no_sam3: bool,
    /// Skip the VLM verifier (no server needed) and export the matched labels (the same as
    /// `--set verify.enabled=false`).
    #[arg(long)]
    pub no_verify: bool,
    /// Images processed in parallel (default: number of CPUs).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub jobs: Option<u32>,
    /// Log lines instead of progress bars.
    #[arg(long, conflicts_with = "quiet")]
    pub log: bool,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// The work directory a review goes into, and who made it and why (recorded with each
/// decision; a decisions file's own `who`/`why` win).
#[derive(Debug, Args)]
pub struct ReviewTarget {
    #[command(flatten)]
    pub work: WorkDirArgs,
    /// Who decided (where a decisions file does not say).
    #[arg(long)]
    pub who: Option<String>,
    /// Why (where a decisions file does not say).
    #[arg(long)]
    pub why: Option<String>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// `curate review …`.
#[derive(Debug, Subcommand)]
pub enum ReviewCommand {
    /// Records the decisions file an audit report saved (remove, restore, relabel masks)
    /// in OUT/overrides.jsonl; the next `curate run` re-exports the panoramas they touch.
    Apply {
        /// The decisions file (`curate-decisions.json`).
        file: PathBuf,
        #[command(flatten)]
        to: ReviewTarget,
    },
    /// Turns masks corrected in an annotation tool back into overrides: a `curate pack
    /// --format voc` folder edited in CVAT (exported as "Segmentation mask 1.1") or by any
    /// tool, or the JSON export of a Label Studio project made from `curate pack --format
    /// label-studio`; each item's changed pixels become its pixel override.
    Import {
        /// The annotation format (voc, label-studio).
        #[arg(long, value_parser = ["voc", "label-studio"])]
        format: String,
        /// voc: the folder with labelmap.txt and SegmentationClass/; label-studio: the
        /// project's JSON export.
        dir: PathBuf,
        #[command(flatten)]
        to: ReviewTarget,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the pipeline: every built stage, skipping what is fresh.
    Run {
        #[command(flatten)]
        args: RunArgs,
        /// Rerun from this stage on (it and all later stages are forced).
        #[arg(long, value_name = "STAGE", conflicts_with = "only")]
        from: Option<StageId>,
        /// Run only this stage (its upstream stages must be done).
        #[arg(long, value_name = "STAGE")]
        only: Option<StageId>,
    },
    /// Run one stage (same as `run --only STAGE`).
    Stage {
        /// The stage: project, sam3, panst3r, match, verify, export.
        stage: StageId,
        #[command(flatten)]
        args: RunArgs,
    },
    /// Explain the projection geometry of a configuration (focal length, FOVs, coverage).
    Project {
        #[command(flatten)]
        config: ConfigArgs,
        /// Print the derived geometry.
        #[arg(long, required = true)]
        explain: bool,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Per-stage done / stale / failed counts of a work directory.
    Status {
        #[command(flatten)]
        work: WorkDirArgs,
        #[command(flatten)]
        config: ConfigArgs,
        /// Also list every item with the state of each stage.
        #[arg(long)]
        items: bool,
        /// Check artifacts against their recorded content hashes, not only their sizes.
        #[arg(long)]
        deep: bool,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// A static HTML report: what the verifier removed, could not judge and kept (sampled),
    /// the unlabelled masks, a page per panorama, decisions to save for `curate review apply`.
    Audit {
        #[command(flatten)]
        work: WorkDirArgs,
        /// Where to write the index (default: OUT/audit/index.html); the other pages and
        /// images go beside it.
        #[arg(long, value_name = "FILE")]
        html: Option<PathBuf>,
        /// Ground truth to compare with: the confusion of the labels, and the masks the
        /// verifier got wrong (needs --dataset).
        #[arg(long, value_name = "DIR", requires = "dataset")]
        gt: Option<PathBuf>,
        /// Class space of --gt (as `curate eval --dataset`).
        #[arg(long, value_name = "NAME", requires = "gt")]
        dataset: Option<String>,
        /// Class table of a plain-folder ground truth (as `curate eval --gt-classes`).
        #[arg(long, value_name = "FILE")]
        gt_classes: Option<PathBuf>,
        #[command(flatten)]
        config: ConfigArgs,
        /// Print the report's data as JSON instead.
        #[arg(long)]
        json: bool,
    },
    /// Score label maps against ground truth: mIoU, mAcc, per class, verifier statistics.
    Eval {
        #[command(flatten)]
        work: WorkDirArgs,
        #[command(flatten)]
        truth: GroundTruthArgs,
        /// Which map to score: raw, matched or verified (default: the last present).
        #[arg(long)]
        stage: Option<LabelSource>,
        #[command(flatten)]
        config: ConfigArgs,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// The paper's ablation tables in one command: a work directory per setting (crop grids,
    /// `--set key=a,b,c` sweeps) under OUT/ablate/, stages shared by fingerprint, each scored
    /// raw / matched / verified (/ consensus); a Markdown table, `--json`, and
    /// OUT/ablate/ablation.png.
    Ablate(AblateArgs),
    /// A curator's decisions back into a work directory (they win over the verifier).
    Review {
        /// What to take in.
        #[command(subcommand)]
        action: ReviewCommand,
    },
    /// Write a self-contained training dataset (Hugging Face imagefolder, MMSegmentation or
    /// COCO panoptic), or a Pascal VOC folder (CVAT) or Label Studio tasks for an annotation
    /// tool, from the fresh labels of a work directory.
    Pack {
        #[command(flatten)]
        work: WorkDirArgs,
        #[command(flatten)]
        options: PackArgs,
        #[command(flatten)]
        config: ConfigArgs,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// What an input folder contains, and why.
    Datasets {
        #[command(flatten)]
        source: InputArgs,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Look at model graphs.
    Models {
        /// What to do.
        #[command(subcommand)]
        command: ModelsCommand,
    },
    /// Write deterministic synthetic test scenes with exact ground truth.
    Synth {
        /// Output folder.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Number of scenes.
        #[arg(long, default_value_t = 3)]
        scenes: u32,
        /// Panoramas per scene.
        #[arg(long, default_value_t = 2)]
        panos: u32,
        /// ERP width (height = width / 2).
        #[arg(long, default_value_t = 1024)]
        width: u32,
        /// Random seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// RGB encoding: jpg or png.
        #[arg(long, default_value = "jpg", value_parser = ["jpg", "png"])]
        format: String,
        /// Folder layout: curate, or realsee3d (viewpoints with exact depth, poses and
        /// covisibility; `--panos` viewpoints per scene; RGB always JPEG).
        #[arg(long, default_value = "curate", value_parser = ["curate", "realsee3d"])]
        layout: String,
    },
}

/// The flags of `curate pack`, turned into the pack module's plain [`PackOptions`].
#[derive(Debug, Clone, Args)]
pub struct PackArgs {
    /// The pack's folder (new, empty, or an earlier pack, which is replaced).
    #[arg(long, value_name = "DIR")]
    pub to: PathBuf,
    /// Layout: hf, mmseg, coco-panoptic, or voc / label-studio (for an annotation tool).
    #[arg(long, value_name = "FORMAT")]
    pub format: PackFormat,
    /// Fraction of scenes (not panoramas) in the validation split, in [0, 1].
    // A negative value is a value (refused by its range), not a flag.
    #[arg(
        long,
        value_name = "F",
        default_value_t = 0.1,
        allow_negative_numbers = true,
        value_parser = crate::pack::parse_fraction
    )]
    pub val_fraction: f64,
    /// copy: the source bytes where no resize is needed, else a resized PNG; link: hard
    /// links (no resize allowed); jpeg: re-encoded JPEG.
    #[arg(long, value_name = "MODE", default_value = "copy")]
    pub images: ImageMode,
    /// Which map: matched or verified (default: the map the work directory exports).
    #[arg(long, value_name = "STAGE", value_parser = parse_pack_stage)]
    pub stage: Option<LabelSource>,
    /// JPEG quality of `--images jpeg`.
    #[arg(long, value_name = "Q", default_value_t = 95,
          value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg_quality: u8,
    /// Stuff classes for coco-panoptic (one name per line; default: the built-in list).
    #[arg(long, value_name = "FILE")]
    pub stuff: Option<PathBuf>,
    /// label-studio: the LOCAL_FILES_DOCUMENT_ROOT Label Studio runs with, when the pack is
    /// a folder below it (default: the document root is the pack itself).
    #[arg(long, value_name = "DIR")]
    pub label_studio_root: Option<PathBuf>,
    /// hf: store the rows as parquet shards (`data/{split}-NNNNN-of-NNNNN.parquet`, images
    /// and labels embedded), as the Hugging Face Hub does, instead of an imagefolder.
    #[arg(long, value_name = "KIND")]
    pub shards: Option<crate::pack::shards::Shards>,
    /// With --shards parquet: the largest shard file (500MB; B, KB, MB, GB, KiB, MiB, GiB).
    /// Rows are never split across shards.
    #[arg(long, value_name = "SIZE", value_parser = crate::pack::shards::parse_size)]
    pub shard_size: Option<u64>,
    /// With --shards parquet: the card's `license` (a Hub identifier, e.g. cc-by-nc-4.0), once
    /// you have checked the source datasets' terms (default: `other`, flagged as not
    /// confirmed).
    #[arg(long, value_name = "ID", value_parser = crate::pack::parse_license)]
    pub license: Option<String>,
}

impl From<PackArgs> for PackOptions {
    fn from(a: PackArgs) -> Self {
        PackOptions {
            to: a.to,
            format: a.format,
            val_fraction: a.val_fraction,
            images: a.images,
            stage: a.stage,
            jpeg_quality: a.jpeg_quality,
            stuff: a.stuff,
            label_studio_root: a.label_studio_root,
            shards: a.shards,
            shard_size: a.shard_size,
            license: a.license,
        }
    }
}

/// A shard `I/N` of the input: the items whose stable hash falls in bucket `I` of `N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Which bucket, `0 ≤ index < count`.
    pub index: u32,
    /// How many.
    pub count: u32,
}

impl Shard {
    /// The whole input.
    pub const ALL: Shard = Shard { index: 0, count: 1 };
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("expected I/N with 0 ≤ I < N, got `{s}`");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: u32 = i.trim().parse().map_err(|_| bad())?;
        let count: u32 = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// `--stage` of `pack`: matched, verified or consensus.
pub(crate) fn parse_pack_stage(s: &str) -> Result<LabelSource, String> {
    match s {
        "matched" => Ok(LabelSource::Matched),
        "verified" => Ok(LabelSource::Verified),
        "consensus" => Ok(LabelSource::Consensus),
        _ => Err(format!("`{s}`: expected matched, verified or consensus")),
    }
}

/// `curate models …`.
#[derive(Debug, Subcommand)]
pub enum ModelsCommand {
    /// A graph's inputs and outputs (names, types, shapes with symbolic dimensions) and which
    /// contract curate knows it fits — SAM3 vision encoder, SAM3 prompt encoder/mask decoder,
    /// PanSt3R — or, when it fits none, what is wrong for the closest. Exit 1 when it fits
    /// none.
    Inspect {
        /// The .onnx file.
        file: PathBuf,
        /// Configuration for the runtime (runtime.onnxruntime, runtime.providers) and the
        /// crop size PanSt3R graphs are checked against.
        #[command(flatten)]
        config: ConfigArgs,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}
