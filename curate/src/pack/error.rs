//! `PackError`, and the helpers that turn I/O and serialisation failures into it.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::artifacts::ArtifactError;
use crate::imageio::ImageError;
use crate::stages::LoadError;
use crate::stages::export::LabelSource;
use crate::store::StoreError;

/// Why a pack could not be written. Nothing is left half-written under `--to`: the pack is
/// built beside it and renamed into place.
#[derive(Debug, thiserror::Error)]
pub enum PackError {
    /// Usage: the request cannot be served as asked (exit 1).
    #[error("{0}")]
    Usage(String),
    /// The stages of the work directory could not be planned.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// `--images link` where an image must be resized.
    #[error(
        "{item}: --images link needs the source at the label size, but {source_path} is \
         {source_w}x{source_h}{turned} and the labels are {label_w}x{label_h}; set \
         export.original_size = true (and rerun `curate run`), or use --images copy|jpeg"
    )]
    LinkNeedsResize {
        /// `dataset/scene/image`.
        item: String,
        /// The source image.
        source_path: PathBuf,
        /// Its stored width.
        source_w: u32,
        /// Its stored height.
        source_h: u32,
        /// `" (stored rotated)"` when EXIF turns it.
        turned: &'static str,
        /// Label width.
        label_w: u32,
        /// Label height.
        label_h: u32,
    },
    /// A hard link could not be made.
    #[error(
        "{item}: --images link: hard-linking {from} as {to} failed: {source}. Hard links need \
         the source and --to on one filesystem; use --images copy"
    )]
    Link {
        /// `dataset/scene/image`.
        item: String,
        /// The source.
        from: PathBuf,
        /// The link.
        to: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// An artifact of an item could not be read.
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
    /// A source image or label could not be decoded or encoded.
    #[error("{item}: {source}")]
    Image {
        /// `dataset/scene/image`.
        item: String,
        /// Why.
        #[source]
        source: ImageError,
    },
    /// A label map holds a value that is no class.
    #[error(
        "{item}: the {stage} map holds label {value}, which is no class of the {classes}-class \
         vocabulary; rerun with `curate run --from match`"
    )]
    ForeignLabel {
        /// `dataset/scene/image`.
        item: String,
        /// The map.
        stage: LabelSource,
        /// The value.
        value: u8,
        /// Vocabulary size.
        classes: usize,
    },
    /// Writing the pack failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Writing a parquet shard failed.
    #[error("writing the parquet shard {path}: {source}")]
    Parquet {
        /// The shard (its temporary name).
        path: PathBuf,
        /// Why.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// Serialising an index file failed.
    #[error("serialising {what}: {source}")]
    Json {
        /// Which file.
        what: &'static str,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
}

impl PackError {
    /// The exit code: 1 for what the user asked, 2 for what failed while writing.
    pub fn exit_code(&self) -> u8 {
        match self {
            PackError::Usage(_) | PackError::LinkNeedsResize { .. } => 1,
            PackError::Load(e) => e.exit_code(),
            _ => 2,
        }
    }
}

pub(super) fn io_err<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> StoreError + 'a {
    move |source| StoreError { action, path: path.to_path_buf(), source }
}

pub(super) fn json_bytes<T: Serialize>(what: &'static str, v: &T) -> Result<Vec<u8>, PackError> {
    let mut b = serde_json::to_vec_pretty(v).map_err(|source| PackError::Json { what, source })?;
    b.push(b'\n');
    Ok(b)
}
