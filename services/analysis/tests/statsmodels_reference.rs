//! Table II against statsmodels: `anova_lm(ols('y ~ C(Object) * C(Day)'), typ=2)` on the
//! committed fixtures, values committed in `fixtures/anova_reference.csv` (written by
//! `fixtures/anova_reference.py`). Every sum of squares, df, F and p must agree to 1e-6.

use std::path::{Path, PathBuf};

use teleop_analysis::{table2::table2, trials};

const TOLERANCE: f64 = 1e-6;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

#[derive(Debug)]
struct Reference {
    fixture: String,
    variable: String,
    term: String,
    values: [Option<f64>; 4],
    n: usize,
}

fn references() -> Vec<Reference> {
    let text = std::fs::read_to_string(fixtures().join("anova_reference.csv")).expect("reference file");
    let records = teleop_analysis::csv::parse(&text).expect("reference CSV parses");
    records
        .iter()
        .skip(1)
        .map(|r| {
            let num = |i: usize| {
                if r.fields[i].is_empty() { None } else { Some(r.fields[i].parse::<f64>().expect("number")) }
            };
            Reference {
                fixture: r.fields[0].clone(),
                variable: r.fields[1].clone(),
                term: r.fields[2].clone(),
                values: [num(3), num(4), num(5), num(6)],
                n: r.fields[7].parse().expect("n"),
            }
        })
        .collect()
}

#[test]
fn anova_matches_statsmodels_on_every_fixture() {
    let refs = references();
    assert!(refs.len() >= 40, "the reference covers three fixtures");
    let mut checked = 0;
    for fixture in ["balanced.csv", "unbalanced.csv", "uneven.csv"] {
        let trials = trials::load(&fixtures().join(fixture)).expect("fixture is valid");
        for anova in table2(&trials) {
            let expected: Vec<&Reference> =
                refs.iter().filter(|r| r.fixture == fixture && r.variable == anova.variable.column()).collect();
            let Ok(table) = &anova.result else {
                assert!(expected.is_empty(), "{fixture} {:?}: statsmodels computed it, we did not", anova.variable);
                continue;
            };
            if expected.is_empty() {
                // Only the all-successful fixture's failures, which statsmodels leaves undefined.
                assert_eq!((fixture, anova.variable.column()), ("balanced.csv", "failures"));
                continue;
            }
            assert_eq!(expected.len(), table.rows.len(), "{fixture} {:?}", anova.variable);
            for r in expected {
                let row = table.row(&r.term).unwrap_or_else(|| panic!("{fixture}: no row {}", r.term));
                assert_eq!(table.n, r.n, "{fixture} {} n", r.variable);
                let ours = [row.sum_sq, row.df, row.f, row.p];
                for (k, (mine, theirs)) in ours.iter().zip(r.values).enumerate() {
                    let what = ["sum_sq", "df", "F", "p"][k];
                    match theirs {
                        Some(v) => {
                            assert!(
                                (mine - v).abs() <= TOLERANCE,
                                "{fixture} {} {} {what}: ours {mine:.12e}, statsmodels {v:.12e}",
                                r.variable,
                                r.term
                            );
                            checked += 1;
                        }
                        None => assert!(mine.is_nan(), "{fixture} {} {} {what} should be empty", r.variable, r.term),
                    }
                }
            }
        }
    }
    assert!(checked >= 130, "only {checked} values compared");
}

#[test]
fn the_f_tail_matches_scipy() {
    // scipy.stats.f.sf(f, d1, d2), including the paper's Table II F values.
    let cases = [
        (2.549, 2.0, 84.0, 0.084_192_980_761_957_94),
        (9.0, 1.0, 4.0, 0.039_941_968_071_718_83),
        (4.571, 1.0, 84.0, 0.035_422_992_922_323_01),
        (0.5, 2.0, 84.0, 0.608_324_257_347_255_8),
        (3.376, 2.0, 66.0, 0.040_185_276_090_459_54),
        (0.235, 1.0, 66.0, 0.629_445_987_717_478_7),
        (50.0, 2.0, 20.0, 1.653_817_168_792_019_4e-8),
        (0.001, 3.0, 7.0, 0.999_951_863_397_894_2),
        (1.0, 1.0, 1.0, 0.5),
        (7.5, 5.0, 200.0, 1.788_793_822_318_763_4e-6),
    ];
    for (f, d1, d2, p) in cases {
        let ours = teleop_analysis::fdist::f_sf(f, d1, d2);
        assert!((ours - p).abs() <= 1e-9 * p, "F({d1}, {d2}) > {f}: {ours} vs {p}");
    }
}
