//! The labels' vocabulary: which map an export comes from, the colour of each class, and
//! `classes.json`.

use serde::{Deserialize, Serialize};

use crate::artifacts::{Artifact, GrayPng};
use crate::config::Config;
use crate::stages::consensus::SEMANTIC_CONSENSUS;
use crate::stages::matching::{SEMANTIC_MATCHED, SEMANTIC_RAW};
use crate::stages::verify::SEMANTIC_VERIFIED;
use crate::vocab::Vocabulary;

/// Which label map an item's export came from (and which `eval --stage` scores).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LabelSource {
    /// PanSt3R splatted (no SAM3).
    Raw,
    /// SAM3 masks with matched labels.
    Matched,
    /// After VLM verification.
    Verified,
    /// After the scene's panoramas checked each other (`consensus`).
    Consensus,
}

impl LabelSource {
    /// Every map, in pipeline order.
    pub const ALL: [LabelSource; 4] =
        [LabelSource::Raw, LabelSource::Matched, LabelSource::Verified, LabelSource::Consensus];

    /// Its name (`raw`, `matched`, `verified`).
    pub fn name(self) -> &'static str {
        match self {
            LabelSource::Raw => "raw",
            LabelSource::Matched => "matched",
            LabelSource::Verified => "verified",
            LabelSource::Consensus => "consensus",
        }
    }

    /// The stage that writes this map.
    pub fn stage(self) -> crate::stage_id::StageId {
        self.artifact().stage()
    }

    /// The artifact holding this map.
    pub fn artifact(self) -> &'static Artifact<GrayPng> {
        match self {
            LabelSource::Raw => &SEMANTIC_RAW,
            LabelSource::Matched => &SEMANTIC_MATCHED,
            LabelSource::Verified => &SEMANTIC_VERIFIED,
            LabelSource::Consensus => &SEMANTIC_CONSENSUS,
        }
    }
}

impl std::fmt::Display for LabelSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for LabelSource {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        LabelSource::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| format!("`{s}`: expected raw, matched, verified or consensus"))
    }
}

/// A deterministic, well-spread colour per class id (golden-angle hues).
pub fn class_color(id: usize) -> [u8; 3] {
    let h = (id as f64 * 0.618_033_988_75).fract();
    let s = 0.55 + 0.45 * ((id * 7 % 3) as f64 / 2.0);
    let v = 0.95 - 0.3 * ((id * 5 % 3) as f64 / 2.0);
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    let (r, g, b) = match i as u32 % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0).round() as u8, (g * 255.0).round() as u8, (b * 255.0).round() as u8]
}

/// `classes.json`: the vocabulary with ids and colours.
pub fn classes_json(vocab: &Vocabulary) -> Result<Vec<u8>, serde_json::Error> {
    #[derive(Serialize)]
    struct C<'a> {
        id: usize,
        name: &'a str,
        color: [u8; 3],
    }
    let v: Vec<C<'_>> = vocab
        .names()
        .iter()
        .enumerate()
        .map(|(id, name)| C { id, name, color: class_color(id) })
        .collect();
    let mut bytes = serde_json::to_vec_pretty(&v)?;
    bytes.push(b'\n');
    Ok(bytes)
}

/// Which map `export` writes under this configuration.
pub fn label_source(config: &Config) -> LabelSource {
    if config.sam3.enabled && config.consensus.enabled {
        LabelSource::Consensus
    } else if config.sam3.enabled && config.verify.enabled {
        LabelSource::Verified
    } else if config.sam3.enabled {
        LabelSource::Matched
    } else {
        LabelSource::Raw
    }
}
