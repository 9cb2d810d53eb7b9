//! The stage ids: the names of the stages on the command line, on disk and in every record,
//! below the stages themselves so that the store, the artifact catalogue and the run record
//! can name a stage without importing it.

/// Declares [`StageId`] from one list: each stage once, in pipeline order, with its name on
/// the command line, on disk and in records (the variant, `ALL` and `name()` all come from
/// it).
macro_rules! stage_ids {
    ($($(#[doc = $doc:literal])* $variant:ident = $name:literal,)*) => {
        /// The stages, in pipeline order.
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize,
            serde::Deserialize,
        )]
        pub enum StageId {
            $($(#[doc = $doc])* #[serde(rename = $name)] $variant,)*
        }

        impl StageId {
            /// All stages in order.
            pub const ALL: [StageId; [$($name),*].len()] = [$(StageId::$variant),*];

            /// The stage's name on the command line and on disk.
            pub fn name(self) -> &'static str {
                match self {
                    $(StageId::$variant => $name,)*
                }
            }
        }
    };
}

stage_ids! {
    /// ERP → perspective crops.
    Project = "project",
    /// Class-agnostic masks on the whole ERP.
    Sam3 = "sam3",
    /// Coarse labels on the crops.
    Panst3r = "panst3r",
    /// Shape–label matching.
    Match = "match",
    /// VLM verification.
    Verify = "verify",
    /// The panoramas of a scene checking each other through depth and poses.
    Consensus = "consensus",
    /// Training labels.
    Export = "export",
}

impl StageId {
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
