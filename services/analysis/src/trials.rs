//! The trials file: one row per trial, validated into [`Trial`]s. The schema is documented
//! in `TRIALS_CSV.md` next to this crate's manifest; [`REQUIRED`] and [`OPTIONAL`] are its
//! columns.

use std::{collections::BTreeMap, fmt, path::Path};

use crate::{csv, error::AnalysisError};

/// Columns every trials file has.
pub const REQUIRED: [&str; 8] = [
    "day",
    "session",
    "object",
    "repetition",
    "success",
    "position_error_cm",
    "orientation_error_deg",
    "completion_time_s",
];

/// Columns the report uses when present. Any other column is kept as an extra.
pub const OPTIONAL: [&str; 5] = ["trial_id", "failure_reason", "placed_dx_cm", "placed_dy_cm", "placed_yaw_deg"];

/// The paper's three configurations of the box (15.5 × 8.25 × 5.5 cm).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Object {
    /// Lying on its lateral face.
    O1,
    /// On its larger base.
    O2,
    /// Standing on its smaller base.
    O3,
}

impl Object {
    pub const ALL: [Object; 3] = [Object::O1, Object::O2, Object::O3];

    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Object::O1 => "O1",
            Object::O2 => "O2",
            Object::O3 => "O3",
        }
    }

    /// Footprint on the table (length along the target's x, width along y), cm.
    #[must_use]
    pub const fn footprint_cm(self) -> (f64, f64) {
        match self {
            Object::O1 => (15.5, 5.5),
            Object::O2 => (15.5, 8.25),
            Object::O3 => (8.25, 5.5),
        }
    }

    fn parse(s: &str) -> Option<Self> {
        match s.trim().to_ascii_uppercase().as_str() {
            "O1" => Some(Object::O1),
            "O2" => Some(Object::O2),
            "O3" => Some(Object::O3),
            _ => None,
        }
    }
}

impl fmt::Display for Object {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Where a placed object ended up relative to the target marker (target frame), for Fig. 4.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub dx_cm: f64,
    pub dy_cm: f64,
    pub yaw_deg: f64,
}

/// One validated trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// Line of the file it came from.
    pub row: usize,
    pub day: u32,
    pub session: u32,
    pub object: Object,
    pub repetition: u32,
    pub success: bool,
    /// Set for every successful trial; for a failed one only if the file gave it.
    pub position_error_cm: Option<f64>,
    pub orientation_error_deg: Option<f64>,
    pub completion_time_s: Option<f64>,
    pub placement: Option<Placement>,
    pub trial_id: Option<String>,
    pub failure_reason: Option<String>,
    pub extras: BTreeMap<String, String>,
}

/// The validated file.
#[derive(Debug, Clone)]
pub struct Trials {
    pub trials: Vec<Trial>,
    /// Extra column names, in file order.
    pub extra_columns: Vec<String>,
}

impl Trials {
    /// Days present, sorted.
    #[must_use]
    pub fn days(&self) -> Vec<u32> {
        let mut d: Vec<u32> = self.trials.iter().map(|t| t.day).collect();
        d.sort_unstable();
        d.dedup();
        d
    }

    /// Objects present, sorted.
    #[must_use]
    pub fn objects(&self) -> Vec<Object> {
        let mut o: Vec<Object> = self.trials.iter().map(|t| t.object).collect();
        o.sort_unstable();
        o.dedup();
        o
    }

    /// (day, session) pairs present, sorted.
    #[must_use]
    pub fn sessions(&self) -> Vec<(u32, u32)> {
        let mut s: Vec<(u32, u32)> = self.trials.iter().map(|t| (t.day, t.session)).collect();
        s.sort_unstable();
        s.dedup();
        s
    }
}

const MISSING: [&str; 5] = ["", "na", "nan", "n/a", "-"];

fn is_missing(s: &str) -> bool {
    MISSING.contains(&s.trim().to_ascii_lowercase().as_str())
}

fn number(row: usize, column: &'static str, s: &str) -> Result<f64, AnalysisError> {
    let v: f64 = s.trim().parse().map_err(|_| AnalysisError::NotNumeric { row, column, value: s.to_owned() })?;
    if !v.is_finite() {
        return Err(AnalysisError::BadValue { row, column, value: s.to_owned(), reason: "must be a finite number" });
    }
    Ok(v)
}

fn positive_integer(row: usize, column: &'static str, s: &str) -> Result<u32, AnalysisError> {
    let t = s.trim();
    if let Ok(v) = t.parse::<u32>()
        && v >= 1
    {
        return Ok(v);
    }
    number(row, column, s)?;
    Err(AnalysisError::BadValue { row, column, value: s.to_owned(), reason: "must be a whole number ≥ 1" })
}

fn boolean(row: usize, column: &'static str, s: &str) -> Result<bool, AnalysisError> {
    match s.trim().to_ascii_lowercase().as_str() {
        "1" | "true" | "yes" | "y" => Ok(true),
        "0" | "false" | "no" | "n" => Ok(false),
        _ => Err(AnalysisError::BadValue {
            row,
            column,
            value: s.to_owned(),
            reason: "must be 1 or 0 (true/false, yes/no)",
        }),
    }
}

/// A metric: required and ≥ 0 for a successful trial, optional for a failed one.
fn metric(row: usize, column: &'static str, s: &str, success: bool) -> Result<Option<f64>, AnalysisError> {
    if is_missing(s) {
        if success {
            return Err(AnalysisError::BadValue {
                row,
                column,
                value: s.to_owned(),
                reason: "a successful trial needs a value",
            });
        }
        return Ok(None);
    }
    let v = number(row, column, s)?;
    if v < 0.0 {
        return Err(AnalysisError::BadValue {
            row, column, value: s.to_owned(), reason: "must be ≥ 0 (a magnitude)"
        });
    }
    Ok(Some(v))
}

fn optional_number(row: usize, column: &'static str, s: Option<&str>) -> Result<Option<f64>, AnalysisError> {
    match s {
        None => Ok(None),
        Some(s) if is_missing(s) => Ok(None),
        Some(s) => number(row, column, s).map(Some),
    }
}

/// Reads and validates a trials file.
pub fn load(path: &Path) -> Result<Trials, AnalysisError> {
    let bytes = std::fs::read(path).map_err(|e| AnalysisError::io(path, e))?;
    let text = String::from_utf8(bytes).map_err(|_| AnalysisError::NotText { path: path.to_owned() })?;
    parse(&text)
}

/// Validates the text of a trials file.
pub fn parse(text: &str) -> Result<Trials, AnalysisError> {
    let records = csv::parse(text)?;
    let Some((header, rows)) = records.split_first() else {
        return Err(AnalysisError::Empty { expected: REQUIRED.join(", ") });
    };
    let names: Vec<String> = header.fields.iter().map(|f| f.trim().to_ascii_lowercase()).collect();
    for (i, name) in names.iter().enumerate() {
        if names[..i].contains(name) {
            return Err(AnalysisError::DuplicateColumn { column: name.clone(), index: i + 1 });
        }
    }
    let index = |column: &str| names.iter().position(|n| n == column);
    let mut required = [0_usize; REQUIRED.len()];
    for (slot, column) in required.iter_mut().zip(REQUIRED) {
        *slot =
            index(column).ok_or_else(|| AnalysisError::MissingColumn { column, found: header.fields.join(", ") })?;
    }
    let optional: Vec<Option<usize>> = OPTIONAL.iter().map(|c| index(c)).collect();
    let extra_columns: Vec<String> =
        names.iter().filter(|n| !REQUIRED.contains(&n.as_str()) && !OPTIONAL.contains(&n.as_str())).cloned().collect();
    if rows.is_empty() {
        return Err(AnalysisError::NoTrials);
    }

    let mut trials = Vec::with_capacity(rows.len());
    let mut seen: BTreeMap<(u32, u32, Object, u32), usize> = BTreeMap::new();
    for record in rows {
        let row = record.line;
        if record.fields.len() != names.len() {
            return Err(AnalysisError::FieldCount { row, expected: names.len(), got: record.fields.len() });
        }
        let field = |i: usize| record.fields[i].as_str();
        let [day, session, object, repetition, success, position, orientation, time] = required;
        let day = positive_integer(row, "day", field(day))?;
        let session = positive_integer(row, "session", field(session))?;
        let object = Object::parse(field(object))
            .ok_or_else(|| AnalysisError::UnknownObject { row, value: field(object).to_owned() })?;
        let repetition = positive_integer(row, "repetition", field(repetition))?;
        let success = boolean(row, "success", field(success))?;
        let position_error_cm = metric(row, "position_error_cm", field(position), success)?;
        let orientation_error_deg = metric(row, "orientation_error_deg", field(orientation), success)?;
        let completion_time_s = metric(row, "completion_time_s", field(time), success)?;
        let opt = |k: usize| optional[k].map(&field);
        let text = |k: usize| opt(k).map(str::trim).filter(|s| !s.is_empty()).map(str::to_owned);
        let placement = match (
            optional_number(row, "placed_dx_cm", opt(2))?,
            optional_number(row, "placed_dy_cm", opt(3))?,
            optional_number(row, "placed_yaw_deg", opt(4))?,
        ) {
            (Some(dx_cm), Some(dy_cm), Some(yaw_deg)) => Some(Placement { dx_cm, dy_cm, yaw_deg }),
            _ => None,
        };
        let extras = extra_columns.iter().filter_map(|c| index(c).map(|i| (c.clone(), field(i).to_owned()))).collect();
        if let Some(first_row) = seen.insert((day, session, object, repetition), row) {
            return Err(AnalysisError::DuplicateTrial {
                first_row,
                second_row: row,
                day,
                session,
                object: object.to_string(),
                repetition,
            });
        }
        trials.push(Trial {
            row,
            day,
            session,
            object,
            repetition,
            success,
            position_error_cm,
            orientation_error_deg,
            completion_time_s,
            placement,
            trial_id: text(0),
            failure_reason: text(1),
            extras,
        });
    }
    let out = Trials { trials, extra_columns };
    let (first_row, last_row) = (rows[0].line, rows[rows.len() - 1].line);
    if let [only] = out.objects().as_slice() {
        return Err(AnalysisError::OneLevel {
            column: "object",
            factor: "Object",
            level: only.to_string(),
            first_row,
            last_row,
        });
    }
    if let [only] = out.days().as_slice() {
        return Err(AnalysisError::OneLevel {
            column: "day",
            factor: "Day",
            level: only.to_string(),
            first_row,
            last_row,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str =
        "day,session,object,repetition,success,position_error_cm,orientation_error_deg,completion_time_s";

    fn file(rows: &[&str]) -> String {
        let mut s = String::from(HEADER);
        for r in rows {
            s.push('\n');
            s.push_str(r);
        }
        s.push('\n');
        s
    }

    const GOOD: [&str; 4] = ["1,1,O1,1,1,2.5,4,16", "1,1,O2,1,0,,,", "2,4,O1,1,1,2.0,3.5,15", "2,4,O2,1,1,1,1,14"];

    #[test]
    fn a_good_file() {
        let t = parse(&file(&GOOD)).expect("valid");
        assert_eq!(t.trials.len(), 4);
        assert_eq!(t.days(), [1, 2]);
        assert_eq!(t.trials[1].row, 3);
        assert!(!t.trials[1].success);
        assert_eq!(t.trials[1].position_error_cm, None);
        assert_eq!(t.sessions(), [(1, 1), (2, 4)]);
    }

    #[test]
    fn extras_and_placements() {
        let text = "Day,Session,Object,Repetition,Success,Position_Error_cm,Orientation_Error_deg,Completion_Time_s,placed_dx_cm,placed_dy_cm,placed_yaw_deg,operator\n\
                    1,1,o1,1,true,2,3,4,1.5,-1,3,anna\n2,1,O3,2,no,,,,,,,anna\n";
        let t = parse(text).expect("valid");
        assert_eq!(t.trials[0].placement, Some(Placement { dx_cm: 1.5, dy_cm: -1.0, yaw_deg: 3.0 }));
        assert_eq!(t.trials[0].extras.get("operator").map(String::as_str), Some("anna"));
        assert_eq!(t.extra_columns, ["operator"]);
        assert_eq!(t.trials[1].placement, None);
    }

    fn err(text: &str) -> String {
        parse(text).expect_err("invalid").to_string()
    }

    #[test]
    fn each_bad_input_names_its_row_and_column() {
        let e = err("");
        assert!(e.contains("row 1") && e.contains("empty"), "{e}");
        let e = err(&file(&[]));
        assert!(e.contains("row 1") && e.contains("no trial"), "{e}");
        let e = err("day,session,object,repetition,success,position_error_cm,orientation_error_deg\n1,1,O1,1,1,2,3\n");
        assert!(e.contains("row 1") && e.contains("missing column 'completion_time_s'"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,2.5,4,16", "2,1,O2,1,1,abc,4,16"]));
        assert!(e.contains("row 3") && e.contains("'position_error_cm'") && e.contains("'abc' is not a number"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,2.5,4,16", "2,1,O4,1,1,1,4,16"]));
        assert!(e.contains("row 3") && e.contains("'object'") && e.contains("O4"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,2.5,4,16", "1,1,O2,1,1,1,4,16"]));
        assert!(e.contains("column 'day'") && e.contains("rows 2–3") && e.contains("two levels"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,2.5,4,16", "2,1,O1,2,1,1,4,16"]));
        assert!(e.contains("column 'object'"), "{e}");
    }

    #[test]
    fn other_value_errors() {
        let e = err(&file(&["1,1,O1,1,maybe,2.5,4,16"]));
        assert!(e.contains("row 2, column 'success'"), "{e}");
        let e = err(&file(&["0,1,O1,1,1,2.5,4,16"]));
        assert!(e.contains("row 2, column 'day'") && e.contains("≥ 1"), "{e}");
        let e = err(&file(&["1.5,1,O1,1,1,2.5,4,16"]));
        assert!(e.contains("row 2, column 'day'"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,,4,16"]));
        assert!(e.contains("row 2, column 'position_error_cm'") && e.contains("needs a value"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,-2,4,16"]));
        assert!(e.contains("≥ 0"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,inf,4,16"]));
        assert!(e.contains("finite"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,2,4"]));
        assert!(e.contains("row 2") && e.contains("7 fields"), "{e}");
        let e = err(&file(&["1,1,O1,1,1,2,4,5", "2,1,O2,1,1,2,4,5", "1,1,O1,1,0,,,"]));
        assert!(e.contains("rows 2 and 4"), "{e}");
        let e = err(&format!("{HEADER},day\n"));
        assert!(e.contains("more than once"), "{e}");
    }
}
