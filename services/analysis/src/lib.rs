//! # teleop-analysis: the paper's statistics from a trials file
//!
//! Owns the trials CSV schema (documented in `TRIALS_CSV.md` beside the manifest) and its
//! validation, and everything `teleop report` writes: Table I (mean and sample standard
//! deviation of position error, orientation error and completion time over successful
//! trials, per object and day and overall, failures as k/n), Table II (two-way ANOVA,
//! Type II sums of squares, factors Object and Day with interaction, as statsmodels'
//! `anova_lm(..., typ=2)` computes it), both as Markdown and CSV, and the SVG figures like
//! the paper's Fig. 4 (placed outlines against the target) and Fig. 5 (error bars and
//! failures per session).
//!
//! It must never guess: a trials file with a missing column, a value that is not a number,
//! an unknown object, a factor with a single level or no rows at all is refused with the
//! row and column named, and nothing is written. It reads files and writes files; it never
//! touches the bus.

pub mod anova;
pub mod csv;
pub mod describe;
pub mod error;
pub mod fdist;
pub mod figures;
pub mod linalg;
pub mod report;
pub mod svg;
pub mod table2;
pub mod tables;
pub mod trials;

pub use error::AnalysisError;
pub use report::{ReportSummary, write_report};
pub use trials::{Object, Trial, Trials};
