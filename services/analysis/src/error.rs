use std::path::PathBuf;

/// Everything that can be wrong with a trials file or the report. Rows are the file's line
/// numbers (the header is row 1), so that a person can find them in an editor.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: the file is not UTF-8 text")]
    NotText { path: PathBuf },
    #[error("row 1: the trials file is empty (expected a header with the columns {expected})")]
    Empty { expected: String },
    #[error("row {row}: malformed CSV: {reason}")]
    Csv { row: usize, reason: String },
    #[error("row 1: missing column '{column}' (the header has: {found})")]
    MissingColumn { column: &'static str, found: String },
    #[error("row 1, column {index} ('{column}'): the column appears more than once")]
    DuplicateColumn { column: String, index: usize },
    #[error("row {row}: {got} fields, but the header has {expected}")]
    FieldCount { row: usize, expected: usize, got: usize },
    #[error("row {row}, column '{column}': '{value}' is not a number")]
    NotNumeric { row: usize, column: &'static str, value: String },
    #[error("row {row}, column '{column}': {reason} (got '{value}')")]
    BadValue { row: usize, column: &'static str, value: String, reason: &'static str },
    #[error("row {row}, column 'object': unknown object '{value}' (expected O1, O2 or O3)")]
    UnknownObject { row: usize, value: String },
    #[error("row 1: the header is there but no trial follows (rows 2… are empty)")]
    NoTrials,
    #[error(
        "rows {first_row}–{last_row}, column '{column}': every trial has {column} {level}; the two-way ANOVA needs at least two levels of {factor}"
    )]
    OneLevel { column: &'static str, factor: &'static str, level: String, first_row: usize, last_row: usize },
    #[error(
        "rows {first_row} and {second_row}: the same trial (day {day}, session {session}, object {object}, repetition {repetition}) appears twice"
    )]
    DuplicateTrial { first_row: usize, second_row: usize, day: u32, session: u32, object: String, repetition: u32 },
    #[error("writing the report: {0}")]
    Output(String),
}

impl AnalysisError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}
