//! `curate`: the PanoSeg3R data-curation pipeline as a resumable batch tool.
//!
//! The binary (`main.rs`) only calls [`entry`]: it parses the arguments, runs the command and
//! maps the outcome to an exit code. The commands live in `app`, the stage runner in
//! `runner`, the stages in `stages`, the freshness rule in `freshness` (ARCHITECTURE.md has
//! the layers). Outside the crate only [`entry`] and [`api`] are public.

/// Writes a line to standard error. A closed stderr (`curate … 2>&1 | head -1`) is not
/// worth a panic: the line is dropped and the command goes on to end quietly.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

pub(crate) mod ablate;
pub mod api;
pub(crate) mod app;
pub(crate) mod args;
pub(crate) mod artifacts;
pub(crate) mod audit;
pub(crate) mod cli;
pub(crate) mod config;
pub(crate) mod datasets;
pub(crate) mod eval;
pub(crate) mod freshness;
pub(crate) mod imageio;
pub(crate) mod lock;
pub(crate) mod masks;
pub(crate) mod models;
pub(crate) mod overrides;
pub(crate) mod pack;
pub(crate) mod pipeline;
pub(crate) mod pool;
pub(crate) mod progress;
pub(crate) mod review;
pub(crate) mod runner;
pub(crate) mod share;
pub(crate) mod signals;
pub(crate) mod stablehash;
pub(crate) mod stage_id;
pub(crate) mod stages;
pub(crate) mod store;
pub(crate) mod summary;
pub(crate) mod synth;
pub(crate) mod timefmt;
pub(crate) mod vocab;
pub(crate) mod workdir;

pub use app::entry;
