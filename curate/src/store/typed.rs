//! A stage's typed record (`stage.json` `stats`): declared once by the stage
//! ([`RecordDecl`]), made by its run, carried by the runner ([`Recorded`]) and read back only
//! through the same declaration.

use std::collections::BTreeMap;
use std::marker::PhantomData;

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::StageRecord;
use crate::stage_id::StageId;

/// A stage's typed record, as one run of it reports it: which stage wrote it and its
/// fields, serialised into `stage.json` (`stats`) and its numbers summed into the run
/// summary. Only a [`RecordDecl`] makes one and only the same declaration reads it back.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recorded {
    stage: Option<StageId>,
    fields: BTreeMap<String, serde_json::Value>,
}

impl Recorded {
    /// The record of a stage result adopted from elsewhere (the shared store): as written.
    pub fn adopted(stage: StageId, fields: BTreeMap<String, serde_json::Value>) -> Self {
        Self { stage: Some(stage), fields }
    }

    /// The numeric fields (summed over items in the run summary).
    pub fn numbers(&self) -> impl Iterator<Item = (&str, f64)> + '_ {
        self.fields.iter().filter_map(|(k, v)| v.as_f64().map(|x| (k.as_str(), x)))
    }

    /// The map as written to `stage.json`.
    pub fn into_map(self) -> BTreeMap<String, serde_json::Value> {
        self.fields
    }
}

/// A stage's declaration of its typed record `T` (`stage.json` `stats`), one static in the
/// stage's module: the stage's run returns its record through it ([`RecordDecl::record`]),
/// and every reader reads it through the same declaration, which checks that the record is
/// that stage's, so nobody can read a `T` another stage wrote.
pub struct RecordDecl<T> {
    stage: StageId,
    record: PhantomData<fn() -> T>,
}

/// Why a stage's typed record could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The record is another stage's.
    #[error("stage.json of `{found}` read as the record of `{stage}`")]
    OtherStage {
        /// The stage whose record was wanted.
        stage: StageId,
        /// The stage that wrote it.
        found: String,
    },
    /// The record does not serialise to a JSON object (a bug).
    #[error("the record of stage `{stage}` must serialise to a JSON object: {detail}")]
    NotAnObject {
        /// The stage.
        stage: StageId,
        /// What it serialised to, or the serialiser's error.
        detail: String,
    },
    /// The record does not parse as the stage's type (another version wrote it).
    #[error("stage `{stage}`: its record does not parse: {source}")]
    Parse {
        /// The stage.
        stage: StageId,
        /// The parser's error.
        source: serde_json::Error,
    },
}

impl RecordError {}

impl<T: Serialize + DeserializeOwned> RecordDecl<T> {
    /// The declaration of `stage`'s record.
    pub const fn new(stage: StageId) -> Self {
        Self { stage, record: PhantomData }
    }

    /// What a run of the stage returns: `record`, a struct whose fields become the keys.
    pub fn record(&self, record: &T) -> Result<Recorded, RecordError> {
        let not_object = |detail: String| RecordError::NotAnObject { stage: self.stage, detail };
        match serde_json::to_value(record) {
            Ok(serde_json::Value::Object(map)) => {
                Ok(Recorded { stage: Some(self.stage), fields: map.into_iter().collect() })
            }
            Ok(other) => Err(not_object(other.to_string())),
            Err(e) => Err(not_object(e.to_string())),
        }
    }

    /// The record as a run reported it; `None` when that run was not this stage's or
    /// reported nothing.
    pub fn of(&self, recorded: &Recorded) -> Option<T> {
        if recorded.stage != Some(self.stage) {
            return None;
        }
        let map: serde_json::Map<String, serde_json::Value> =
            recorded.fields.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        serde_json::from_value(serde_json::Value::Object(map)).ok()
    }

    /// The record in this stage's `stage.json`.
    pub fn read(&self, record: &StageRecord) -> Result<T, RecordError> {
        if record.stage != self.stage.name() {
            return Err(RecordError::OtherStage { stage: self.stage, found: record.stage.clone() });
        }
        let map: serde_json::Map<String, serde_json::Value> =
            record.stats.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        serde_json::from_value(serde_json::Value::Object(map))
            .map_err(|source| RecordError::Parse { stage: self.stage, source })
    }
}
