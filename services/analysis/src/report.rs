//! `teleop report`: reads a trials file and writes every table and figure into a directory.

use std::{
    fmt::Write as _,
    path::{Path, PathBuf},
};

use crate::{
    describe::table1,
    error::AnalysisError,
    figures,
    table2::{VariableAnova, table2},
    tables,
    trials::{self, Trials},
};

/// Files a report consists of, relative to its directory.
pub const FILES: [&str; 7] = [
    "report.md",
    "table1.md",
    "table1.csv",
    "table2_anova.md",
    "table2_anova.csv",
    "fig4_placements.svg",
    "fig5_errors.svg",
];

/// What was written.
#[derive(Debug, Clone)]
pub struct ReportSummary {
    pub out_dir: PathBuf,
    pub files: Vec<PathBuf>,
    pub trials: usize,
    pub failures: usize,
    pub anova_unavailable: Vec<String>,
}

fn write(dir: &Path, name: &str, text: &str, files: &mut Vec<PathBuf>) -> Result<(), AnalysisError> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| AnalysisError::io(&path, e))?;
    files.push(path);
    Ok(())
}

/// Validates `trials_csv` and writes the report into `out_dir` (created if needed). Nothing
/// is written when the file is invalid.
pub fn write_report(trials_csv: &Path, out_dir: &Path) -> Result<ReportSummary, AnalysisError> {
    let trials = trials::load(trials_csv)?;
    write_report_for(&trials, &trials_csv.display().to_string(), out_dir)
}

/// The same, for trials already loaded; `source` names them in the report.
pub fn write_report_for(trials: &Trials, source: &str, out_dir: &Path) -> Result<ReportSummary, AnalysisError> {
    std::fs::create_dir_all(out_dir).map_err(|e| AnalysisError::io(out_dir, e))?;
    let t1 = table1(trials);
    let t2 = table2(trials);
    let mut files = Vec::new();
    let t1_md = tables::table1_markdown(&t1);
    let t2_md = tables::table2_markdown(&t2);
    write(out_dir, "table1.md", &t1_md, &mut files)?;
    write(out_dir, "table1.csv", &tables::table1_csv(&t1), &mut files)?;
    write(out_dir, "table2_anova.md", &t2_md, &mut files)?;
    write(out_dir, "table2_anova.csv", &tables::table2_csv(&t2), &mut files)?;
    write(out_dir, "fig4_placements.svg", &figures::fig4(trials), &mut files)?;
    write(out_dir, "fig5_errors.svg", &figures::fig5(trials), &mut files)?;
    let failures = trials.trials.iter().filter(|t| !t.success).count();
    write(out_dir, "report.md", &report_markdown(trials, source, &t1_md, &t2_md, &t2), &mut files)?;
    files.rotate_right(1);
    let anova_unavailable =
        t2.iter().filter_map(|a| a.result.as_ref().err().map(|why| format!("{}: {why}", a.variable.label()))).collect();
    Ok(ReportSummary { out_dir: out_dir.to_owned(), files, trials: trials.trials.len(), failures, anova_unavailable })
}

fn report_markdown(trials: &Trials, source: &str, t1: &str, t2: &str, anovas: &[VariableAnova]) -> String {
    let n = trials.trials.len();
    let failures = trials.trials.iter().filter(|t| !t.success).count();
    let mut s = String::new();
    let _ = writeln!(s, "# Pick-and-place results\n");
    let _ = writeln!(
        s,
        "Source: `{source}`: {n} trials, {} successful ({:.2} %), {failures} failed; objects {}; days {}; {} sessions.\n",
        n - failures,
        100.0 * (n - failures) as f64 / n.max(1) as f64,
        trials.objects().iter().map(ToString::to_string).collect::<Vec<_>>().join(", "),
        trials.days().iter().map(ToString::to_string).collect::<Vec<_>>().join(", "),
        trials.sessions().len(),
    );
    let _ = writeln!(s, "## Table I: performance per object and day\n");
    let _ = writeln!(s, "Means and sample standard deviations over the successful trials; failures over all trials.\n");
    s.push_str(t1);
    let _ = writeln!(s, "\n## Table II: two-way ANOVA (Type II), factors Object and Day with interaction\n");
    let _ = writeln!(
        s,
        "Error metrics over the successful trials, failures (1 = failed) over all trials; `y ~ C(Object) * C(Day)`.\n"
    );
    s.push_str(t2);
    let significant: Vec<String> = anovas
        .iter()
        .filter_map(|a| a.result.as_ref().ok().map(|t| (a.variable, t)))
        .flat_map(|(v, t)| {
            t.rows.iter().filter(|r| r.p < 0.05).map(move |r| format!("{} — {} (p = {:.3})", v.label(), r.term, r.p))
        })
        .collect();
    let _ = writeln!(
        s,
        "\nEffects significant at 0.05: {}.\n",
        if significant.is_empty() { "none".to_owned() } else { significant.join("; ") }
    );
    let _ = writeln!(s, "## Figures\n\n![Fig. 4](fig4_placements.svg)\n\n![Fig. 5](fig5_errors.svg)");
    s
}
