//! The stage ids: the names of the stages on the command line, on disk and in every record,
//! below the stages themselves so that the store, the artifact catalogue and the run record
//! can name a stage without importing it.

/// The stages, in pipeline order.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum StageId {
    /// ERP → perspective crops.
    Project,
    /// Class-agnostic masks on the whole ERP.
    Sam3,
    /// Coarse labels on the crops.
    Panst3r,
    /// Shape–label matching.
    Match,
    /// VLM verification.
    Verify,
    /// Training labels.
    Export,
}

impl StageId {
    /// All stages in order.
    pub const ALL: [StageId; 6] = [
        StageId::Project,
        StageId::Sam3,
        StageId::Panst3r,
        StageId::Match,
        StageId::Verify,
        StageId::Export,
    ];

    /// The stage's name on the command line and on disk.
    pub fn name(self) -> &'static str {
        match self {
            StageId::Project => "project",
            StageId::Sam3 => "sam3",
            StageId::Panst3r => "panst3r",
            StageId::Match => "match",
            StageId::Verify => "verify",
            StageId::Export => "export",
        }
    }

    /// Parses a stage name.
    pub fn parse(name: &str) -> Option<StageId> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for StageId {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        StageId::parse(s).ok_or_else(|| {
            format!(
                "unknown stage `{s}`; stages: {}",
                StageId::ALL.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
            )
        })
    }
}
