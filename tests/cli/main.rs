//! End-to-end tests: the real `curate` binary on the committed fixtures, one temporary
//! directory per test.
//!
//! A test that needs what `make test` cannot count on (root, torch, another venv) is
//! `#[ignore = "needs …: make <target>"]`, so it reports skipped rather than passed; the
//! make target runs it with `--run-ignored only`, and there a missing precondition fails it.

// Test helpers panic on purpose: a failed setup step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod util;

mod verify;
mod voc;

mod profiles;

mod ablate;
mod audit;
mod consensus;
mod datasets;
mod geometry;
mod hardening;
mod label_studio;
mod layers;
mod limits;
mod matching;
mod messages;
mod models;
mod names;
mod pack;
mod panst3r;
mod project;
mod runner;
mod safety;
mod sam3_tracker_tiny;
mod scale;
mod stalls;
