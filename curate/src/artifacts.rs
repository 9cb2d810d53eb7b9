//! The artifact machinery: an [`Artifact<C>`] names one file a stage writes for an item (its
//! stage, its path inside the stage directory) and its codec `C`, which both encodes what the
//! stage writes ([`Encode`], through `StageWriter::put`) and decodes what readers get. Each
//! stage declares its own artifacts in its module; downstream stages, `audit`, `eval` and
//! `pack` read through those declarations, and a read checks that the stage that wrote the
//! file is fresh for the item, so nobody reads a stale or half-written result by accident.

use std::borrow::Cow;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use serde::Serialize;

use crate::imageio::{ImageError, decode_gray, decode_rgb_sized, png_gray, png_gray16, png_rgb};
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

impl ArtifactError {}

/// A JSON artifact holding a `T`.
pub struct Json<T>(PhantomData<fn() -> T>);
/// A JSON-lines artifact, one `T` per line.
pub struct Jsonl<T>(PhantomData<fn() -> T>);
/// An 8-bit grey PNG (label maps).
pub struct GrayPng;
/// A 16-bit grey PNG (instance and component ids).
pub struct Gray16Png;
/// An RGB image (crops), written as PNG.
pub struct RgbImage;
/// Bytes the stage encoded itself (the verifier's crops, PNG or JPEG as it sent them).
pub struct Bytes;

/// Why an artifact could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// An image encoder failed (the item fails).
    #[error(transparent)]
    Image(#[from] ImageError),
    /// A value did not serialise (a bug: the run stops).
    #[error("serialising {rel}: {source}")]
    Json {
        /// The artifact.
        rel: String,
        /// The serialiser's error.
        source: serde_json::Error,
    },
}

/// A codec that encodes `V` into an artifact's bytes: the one encoding of that file.
pub trait Encode<V: ?Sized> {
    /// The bytes of `value` for the artifact at `rel`.
    fn encode(rel: &str, value: &V) -> Result<Vec<u8>, EncodeError>;
}

/// Pretty JSON, stable key order, trailing newline.
impl<T: Serialize> Encode<T> for Json<T> {
    fn encode(rel: &str, value: &T) -> Result<Vec<u8>, EncodeError> {
        let mut v = serde_json::to_vec_pretty(value)
            .map_err(|source| EncodeError::Json { rel: rel.into(), source })?;
        v.push(b'\n');
        Ok(v)
    }
}

/// One compact JSON value per line, each line ending in a newline.
impl<T: Serialize> Encode<[T]> for Jsonl<T> {
    fn encode(rel: &str, values: &[T]) -> Result<Vec<u8>, EncodeError> {
        let mut out = Vec::new();
        for v in values {
            serde_json::to_writer(&mut out, v)
                .map_err(|source| EncodeError::Json { rel: rel.into(), source })?;
            out.push(b'\n');
        }
        Ok(out)
    }
}

impl Encode<Gray8> for GrayPng {
    fn encode(rel: &str, img: &Gray8) -> Result<Vec<u8>, EncodeError> {
        Ok(png_gray(rel, img)?)
    }
}

/// A 16-bit id map to write: `width × height` values, row-major.
pub struct IdMap<'a> {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// The ids.
    pub ids: &'a [u16],
}

impl Encode<IdMap<'_>> for Gray16Png {
    fn encode(rel: &str, map: &IdMap<'_>) -> Result<Vec<u8>, EncodeError> {
        Ok(png_gray16(rel, map.width, map.height, map.ids)?)
    }
}

impl Encode<Rgb8> for RgbImage {
    fn encode(rel: &str, img: &Rgb8) -> Result<Vec<u8>, EncodeError> {
        Ok(png_rgb(rel, img)?)
    }
}

impl Encode<[u8]> for Bytes {
    fn encode(_rel: &str, bytes: &[u8]) -> Result<Vec<u8>, EncodeError> {
        Ok(bytes.to_vec())
    }
}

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

    /// The bytes of `value` in this artifact's encoding.
    pub fn encode<V: ?Sized>(&self, value: &V) -> Result<Vec<u8>, EncodeError>
    where
        C: Encode<V>,
    {
        C::encode(&self.rel, value)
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
