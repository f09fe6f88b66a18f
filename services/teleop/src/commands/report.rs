//! `teleop report --trials trials.csv --out DIR`: Table I, Table II (two-way ANOVA), and the
//! figures, from a trials file (schema: `services/analysis/TRIALS_CSV.md`).

use crate::cli::ReportArgs;

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    let summary = teleop_analysis::write_report(&args.trials, &args.out)?;
    println!("teleop report: {} trials ({} failed) from {}", summary.trials, summary.failures, args.trials.display());
    for f in &summary.files {
        println!("  {}", f.display());
    }
    for why in &summary.anova_unavailable {
        println!("  note: ANOVA not computed for {why}");
    }
    Ok(())
}
