//! The artifact catalogue: every file a stage writes for an item, with its stage, its path
//! inside the stage directory and how it is decoded. Stages write through these names and
//! downstream stages, `audit` and `eval` read through them; a read checks that the stage
//! that wrote the file is fresh for the item, so nobody reads a stale or half-written
//! result by accident.

use std::borrow::Cow;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use crate::imageio::{decode_gray, decode_rgb_sized};
use crate::records::{
    Cameras, LabelledRecord, MaskRecord, Matches, Regions, VerdictRecord, VerifySummary,
};
use crate::stage_id::StageId;
use projection::{Gray8, Rgb8};

/// An item as a reader of artifacts sees it: where it lives and which of its stages are
/// fresh.
pub trait ItemView {
    /// `work/<dataset>/<scene>/<image>`.
    fn item_dir(&self) -> &Path;
    /// `dataset/scene/image`, for messages.
    fn item_name(&self) -> String;
    /// `None` when `stage` is fresh for this item; otherwise what it is instead ("stale",
    /// "missing", "failed: …", "blocked by sam3").
    fn state_of(&self, stage: StageId) -> Option<String>;
}

/// Why an artifact could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    /// The stage that writes it is not fresh for the item.
    #[error(
        "{item}: stage `{stage}` is {state}, so its {rel} cannot be used; run `curate run` (or `--from {stage}`)"
    )]
    NotFresh {
        /// `dataset/scene/image`.
        item: String,
        /// The stage.
        stage: StageId,
        /// Its state.
        state: String,
        /// The artifact.
        rel: String,
    },
    /// The file could not be read or decoded.
    #[error("{item}: {detail}")]
    Unreadable {
        /// `dataset/scene/image`.
        item: String,
        /// The stage that wrote it.
        stage: StageId,
        /// The file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

impl ArtifactError {
    /// The stage whose artifact it is.
    pub fn stage(&self) -> StageId {
        match self {
            ArtifactError::NotFresh { stage, .. } | ArtifactError::Unreadable { stage, .. } => {
                *stage
            }
        }
    }
}

/// A JSON artifact holding a `T`.
pub struct Json<T>(PhantomData<fn() -> T>);
/// A JSON-lines artifact, one `T` per line.
pub struct Jsonl<T>(PhantomData<fn() -> T>);
/// An 8-bit grey PNG (label maps).
pub struct GrayPng;
/// A 16-bit grey PNG (instance and component ids).
pub struct Gray16Png;
/// An RGB image (crops).
pub struct RgbImage;

/// One artifact of a stage: `<item>/<stage>/<rel>`, decoded as `C`.
pub struct Artifact<C> {
    stage: StageId,
    rel: Cow<'static, str>,
    codec: PhantomData<fn() -> C>,
}

impl<C> Artifact<C> {
    /// A fixed artifact.
    pub const fn new(stage: StageId, rel: &'static str) -> Self {
        Self { stage, rel: Cow::Borrowed(rel), codec: PhantomData }
    }

    /// One of a family (`crops/07.png`).
    pub fn indexed(stage: StageId, rel: String) -> Self {
        Self { stage, rel: Cow::Owned(rel), codec: PhantomData }
    }

    /// The stage that writes it.
    pub fn stage(&self) -> StageId {
        self.stage
    }

    /// Its path inside the stage directory, `/`-separated (what a stage writes).
    pub fn rel(&self) -> &str {
        &self.rel
    }

    /// Its path relative to the item directory (`sam3/masks.json`).
    pub fn item_rel(&self) -> String {
        format!("{}/{}", self.stage.name(), self.rel)
    }

    /// Its path for the item at `item_dir`.
    pub fn path(&self, item_dir: &Path) -> PathBuf {
        item_dir.join(self.stage.name()).join(self.rel.as_ref())
    }

    fn checked(&self, item: &dyn ItemView) -> Result<PathBuf, ArtifactError> {
        if let Some(state) = item.state_of(self.stage) {
            return Err(ArtifactError::NotFresh {
                item: item.item_name(),
                stage: self.stage,
                state,
                rel: self.rel.to_string(),
            });
        }
        Ok(self.path(item.item_dir()))
    }

    fn unreadable(&self, item: &dyn ItemView, path: &Path, detail: String) -> ArtifactError {
        ArtifactError::Unreadable {
            item: item.item_name(),
            stage: self.stage,
            path: path.into(),
            detail,
        }
    }

    fn bytes(&self, item: &dyn ItemView) -> Result<(PathBuf, Vec<u8>), ArtifactError> {
        let path = self.checked(item)?;
        match std::fs::read(&path) {
            Ok(b) => Ok((path, b)),
            Err(e) => Err(self.unreadable(item, &path, format!("reading {}: {e}", path.display()))),
        }
    }
}

impl<T: DeserializeOwned> Artifact<Json<T>> {
    /// Reads and parses it.
    pub fn read(&self, item: &dyn ItemView) -> Result<T, ArtifactError> {
        let (path, bytes) = self.bytes(item)?;
        serde_json::from_slice(&bytes)
            .map_err(|e| self.unreadable(item, &path, format!("parsing {}: {e}", path.display())))
    }
}

impl<T: DeserializeOwned> Artifact<Jsonl<T>> {
    /// Reads and parses every non-empty line.
    pub fn read(&self, item: &dyn ItemView) -> Result<Vec<T>, ArtifactError> {
        let (path, bytes) = self.bytes(item)?;
        let text = String::from_utf8_lossy(&bytes);
        text.lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| {
                serde_json::from_str(l).map_err(|e| {
                    self.unreadable(
                        item,
                        &path,
                        format!("parsing {} line {}: {e}", path.display(), i + 1),
                    )
                })
            })
            .collect()
    }
}

impl Artifact<GrayPng> {
    /// Decodes it, requiring `width × height`.
    pub fn read(
        &self,
        item: &dyn ItemView,
        width: u32,
        height: u32,
    ) -> Result<Gray8, ArtifactError> {
        let path = self.checked(item)?;
        decode_gray(&path, width, height).map_err(|e| self.unreadable(item, &path, e.to_string()))
    }
}

impl Artifact<Gray16Png> {
    /// Decodes it, requiring `width × height`.
    pub fn read(
        &self,
        item: &dyn ItemView,
        width: u32,
        height: u32,
    ) -> Result<Vec<u16>, ArtifactError> {
        let path = self.checked(item)?;
        let img = image::open(&path)
            .map_err(|e| self.unreadable(item, &path, format!("decoding {}: {e}", path.display())))?
            .into_luma16();
        if img.dimensions() != (width, height) {
            let (w, h) = img.dimensions();
            return Err(self.unreadable(
                item,
                &path,
                format!("{} is {w}x{h}, expected {width}x{height}", path.display()),
            ));
        }
        Ok(img.into_raw())
    }
}

impl Artifact<RgbImage> {
    /// Decodes it, requiring `width × height`.
    pub fn read(
        &self,
        item: &dyn ItemView,
        width: u32,
        height: u32,
    ) -> Result<Rgb8, ArtifactError> {
        let path = self.checked(item)?;
        decode_rgb_sized(&path, width, height)
            .map_err(|e| self.unreadable(item, &path, e.to_string()))
    }
}

/// `project/cameras.json`.
pub static CAMERAS: Artifact<Json<Cameras>> = Artifact::new(StageId::Project, "cameras.json");

/// `project/crops/NN.png`.
pub fn crop(index: usize) -> Artifact<RgbImage> {
    Artifact::indexed(StageId::Project, format!("crops/{index:02}.png"))
}

/// `sam3/masks.json`.
pub static MASKS: Artifact<Json<Vec<MaskRecord>>> = Artifact::new(StageId::Sam3, "masks.json");

/// `panst3r/regions.json`.
pub static REGIONS: Artifact<Json<Regions>> = Artifact::new(StageId::Panst3r, "regions.json");

/// `panst3r/regions/NN.png`: crop `index`'s label map.
pub fn region_map(index: usize) -> Artifact<GrayPng> {
    Artifact::indexed(StageId::Panst3r, format!("regions/{index:02}.png"))
}

/// `panst3r/regions/NN.ids.png`: crop `index`'s component ids (`regions = "components"`).
pub fn region_ids(index: usize) -> Artifact<Gray16Png> {
    Artifact::indexed(StageId::Panst3r, format!("regions/{index:02}.ids.png"))
}

/// `match/matches.json`.
pub static MATCHES: Artifact<Json<Matches>> = Artifact::new(StageId::Match, "matches.json");
/// `match/semantic_raw.png`: the splatted PanSt3R labels alone.
pub static SEMANTIC_RAW: Artifact<GrayPng> = Artifact::new(StageId::Match, "semantic_raw.png");
/// `match/semantic_matched.png`.
pub static SEMANTIC_MATCHED: Artifact<GrayPng> =
    Artifact::new(StageId::Match, "semantic_matched.png");
/// `match/instances_matched.png`.
pub static INSTANCES_MATCHED: Artifact<Gray16Png> =
    Artifact::new(StageId::Match, "instances_matched.png");

/// `verify/verdicts.jsonl`.
pub static VERDICTS: Artifact<Jsonl<VerdictRecord>> =
    Artifact::new(StageId::Verify, "verdicts.jsonl");
/// `verify/labelled.jsonl`: unlabelled masks asked the class question
/// (`verify.label_unlabelled`; absent otherwise).
pub static LABELLED: Artifact<Jsonl<LabelledRecord>> =
    Artifact::new(StageId::Verify, "labelled.jsonl");
/// `verify/semantic_verified.png`.
pub static SEMANTIC_VERIFIED: Artifact<GrayPng> =
    Artifact::new(StageId::Verify, "semantic_verified.png");
/// `verify/instances_verified.png`.
pub static INSTANCES_VERIFIED: Artifact<Gray16Png> =
    Artifact::new(StageId::Verify, "instances_verified.png");
/// `verify/summary.json`.
pub static VERIFY_SUMMARY: Artifact<Json<VerifySummary>> =
    Artifact::new(StageId::Verify, "summary.json");

/// `verify/crops/<mask>.<ext>`: the red-outlined crop shown to the verifier.
pub fn verify_crop(mask: u32, ext: &str) -> Artifact<()> {
    Artifact::indexed(StageId::Verify, format!("crops/{mask}.{ext}"))
}
