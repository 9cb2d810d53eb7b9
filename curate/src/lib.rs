//! `curate`: the PanoSeg3R data-curation pipeline as a resumable batch tool.
//!
//! The binary (`main.rs`) only parses arguments and maps the outcome to an exit code; the
//! commands live in [`app`], the stage runner in [`runner`], the stages in [`stages`], the freshness rule in
//! [`freshness`].

/// Writes a line to standard error. A closed stderr (`curate … 2>&1 | head -1`) is not
/// worth a panic: the line is dropped and the command goes on to end quietly.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

pub mod ablate;
pub mod app;
pub mod args;
pub mod artifacts;
pub mod audit;
pub mod cli;
pub mod config;
pub mod datasets;
pub mod eval;
pub mod freshness;
pub mod imageio;
pub mod lock;
pub mod masks;
pub mod models;
pub mod overrides;
pub mod pack;
pub mod pipeline;
pub mod pool;
pub mod progress;
pub mod review;
pub mod runner;
pub mod share;
pub mod signals;
pub mod stablehash;
pub mod stage_id;
pub mod stages;
pub mod store;
pub mod summary;
pub mod synth;
pub mod timefmt;
pub mod vocab;
pub mod workdir;
