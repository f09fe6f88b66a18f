//! Tables I and II as Markdown (for people) and CSV (for other tools; full precision).

use std::fmt::Write as _;

use crate::{
    anova::TERM_RESIDUAL,
    csv::quote,
    describe::{Group, Stat, Table1},
    table2::VariableAnova,
    trials::Object,
};

fn fixed(v: f64, decimals: usize) -> String {
    if v.is_finite() { format!("{v:.decimals$}") } else { "—".into() }
}

/// Full precision for CSV (shortest representation that reads back to the same double).
fn full(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else if v.is_infinite() {
        if v > 0.0 { "inf".into() } else { "-inf".into() }
    } else {
        format!("{v}")
    }
}

fn object_label(o: Option<Object>) -> String {
    o.map_or_else(|| "All".into(), |o| o.to_string())
}

fn day_label(d: Option<u32>) -> String {
    d.map_or_else(|| "Overall".into(), |d| format!("Day {d}"))
}

/// Table I as Markdown, laid out like the paper: metrics down, object × day across.
#[must_use]
pub fn table1_markdown(t: &Table1) -> String {
    let groups: Vec<&Group> = t.groups.iter().collect();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| Metric | {} |",
        groups
            .iter()
            .map(|g| format!("{} {}", object_label(g.object), day_label(g.day)))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    let _ = writeln!(s, "|---|{}", "---:|".repeat(groups.len()));
    // (label, the statistic of a group, mean (true) or standard deviation (false))
    type Row = (&'static str, fn(&Group) -> Stat, bool);
    let rows: [Row; 6] = [
        ("Position mean [cm]", |g| g.position_cm, true),
        ("Position std dev [cm]", |g| g.position_cm, false),
        ("Orientation mean [deg]", |g| g.orientation_deg, true),
        ("Orientation std dev [deg]", |g| g.orientation_deg, false),
        ("Completion time mean [s]", |g| g.time_s, true),
        ("Completion time std dev [s]", |g| g.time_s, false),
    ];
    for (label, stat, mean) in rows {
        let cells: Vec<String> =
            groups.iter().map(|g| fixed(if mean { stat(g).mean } else { stat(g).std }, 2)).collect();
        let _ = writeln!(s, "| {label} | {} |", cells.join(" | "));
    }
    let _ =
        writeln!(s, "| Failures | {} |", groups.iter().map(|g| g.failures_k_of_n()).collect::<Vec<_>>().join(" | "));
    s
}

pub const TABLE1_CSV_HEADER: &str = "object,day,trials,successes,failures,position_error_mean_cm,position_error_std_cm,orientation_error_mean_deg,orientation_error_std_deg,completion_time_mean_s,completion_time_std_s";

/// Table I as CSV: one row per group (`day` = `overall` for the overall columns).
#[must_use]
pub fn table1_csv(t: &Table1) -> String {
    let mut s = String::from(TABLE1_CSV_HEADER);
    s.push('\n');
    for g in &t.groups {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{}",
            object_label(g.object),
            g.day.map_or_else(|| "overall".into(), |d| d.to_string()),
            g.trials,
            g.trials - g.failures,
            g.failures,
            full(g.position_cm.mean),
            full(g.position_cm.std),
            full(g.orientation_deg.mean),
            full(g.orientation_deg.std),
            full(g.time_s.mean),
            full(g.time_s.std),
        );
    }
    s
}

/// Table II as Markdown: one block per variable, as in the paper.
#[must_use]
pub fn table2_markdown(anovas: &[VariableAnova]) -> String {
    let mut s = String::from("| Variable | Sum of Squares | df | F-value | p-value |\n|---|---:|---:|---:|---:|\n");
    for a in anovas {
        match &a.result {
            Ok(table) => {
                let _ = writeln!(s, "| **{}** (n = {}) | | | | |", a.variable.label(), table.n);
                for r in &table.rows {
                    let (f, p) = if r.term == TERM_RESIDUAL {
                        (String::new(), String::new())
                    } else {
                        (fixed(r.f, 3), fixed(r.p, 3))
                    };
                    let _ = writeln!(s, "| {} | {} | {} | {f} | {p} |", r.term, fixed(r.sum_sq, 2), fixed(r.df, 0));
                }
            }
            Err(why) => {
                let _ = writeln!(s, "| **{}** | not computed: {why} | | | |", a.variable.label());
            }
        }
    }
    s
}

pub const TABLE2_CSV_HEADER: &str = "variable,term,sum_sq,df,F,p,n,note";

/// Table II as CSV, full precision, statsmodels' term names.
#[must_use]
pub fn table2_csv(anovas: &[VariableAnova]) -> String {
    let mut s = String::from(TABLE2_CSV_HEADER);
    s.push('\n');
    for a in anovas {
        match &a.result {
            Ok(table) => {
                for r in &table.rows {
                    let _ = writeln!(
                        s,
                        "{},{},{},{},{},{},{},",
                        a.variable.column(),
                        r.term,
                        full(r.sum_sq),
                        full(r.df),
                        full(r.f),
                        full(r.p),
                        table.n
                    );
                }
            }
            Err(why) => {
                let _ = writeln!(s, "{},,,,,,,{}", a.variable.column(), quote(&why.to_string()));
            }
        }
    }
    s
}
