//! The crate's public surface besides the binary's [`entry`](crate::entry): what code outside
//! it drives — the benches (the hot paths, side by side with the alternative a user would
//! pick), the test kit (the stand-in judge knows the synthetic classes) and the end-to-end
//! tests (they decode the stages' files and check the geometry against its reference).
//! Everything else is `pub(crate)`: the modules, their types and their fields may change
//! without notice.

pub use crate::config::{Config, RuntimeConfig};
pub use crate::datasets::{Record, discover, load_depth};
pub use crate::imageio::jpeg_rgb;
pub use crate::masks::{BitMask, PixelBox, fill_small, rle};
pub use crate::models::{Input, load};
pub use crate::stages::matching::{MatchStage, core::compose};
pub use crate::stages::sam3::amg::{AmgParams, GeneratedMask, Prediction, Predictor, generate};
pub use crate::stages::sam3::{MaskRecord, merge_seam, roll_left};
pub use crate::stages::verify::crop::render as render_crop;
pub use crate::store::hash_bytes;
pub use crate::synth::{CLASSES, DEPTH_SCALE, generate_scene, render_viewpoint, viewpoints};
pub use crate::vocab::Vocabulary;
