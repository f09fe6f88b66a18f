//! Two-way ANOVA with interaction, Type II sums of squares: the paper's Table II, and what
//! `statsmodels`' `anova_lm(ols("y ~ C(Object) * C(Day)"), typ=2)` computes.
//!
//! With treatment-coded dummies for Object (A) and Day (B):
//!
//! - SS(A)  = RSS(B) − RSS(A + B),   df = a − 1
//! - SS(B)  = RSS(A) − RSS(A + B),   df = b − 1
//! - SS(AB) = RSS(A + B) − RSS(A + B + AB),   df = (a − 1)(b − 1)
//! - Residual = RSS(A + B + AB),   df = n − a·b
//!
//! and every F uses the residual mean square of the full model. Type II tests each main
//! effect after the other one but before the interaction, which is what one wants for
//! unbalanced designs (lost trials) when the interaction is small.
//!
//! An Object × Day cell without any observation leaves the interaction inestimable; the
//! ANOVA is then refused with the cell named, rather than computed on a rank-deficient
//! design whose degrees of freedom would be ambiguous.

use std::fmt;

use crate::{fdist::f_sf, linalg::least_squares};

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct AnovaRow {
    /// `C(Object)`, `C(Day)`, `C(Object):C(Day)` or `Residual`, as statsmodels names them.
    pub term: &'static str,
    pub sum_sq: f64,
    pub df: f64,
    /// NaN for the residual row.
    pub f: f64,
    pub p: f64,
}

/// The table for one dependent variable.
#[derive(Debug, Clone, PartialEq)]
pub struct AnovaTable {
    pub rows: Vec<AnovaRow>,
    pub n: usize,
}

impl AnovaTable {
    #[must_use]
    pub fn row(&self, term: &str) -> Option<&AnovaRow> {
        self.rows.iter().find(|r| r.term == term)
    }
}

/// Why an ANOVA could not be computed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AnovaUnavailable {
    OneLevel { factor: &'static str },
    EmptyCell { a: String, b: String },
    NoResidualDf { n: usize, cells: usize },
}

impl fmt::Display for AnovaUnavailable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::OneLevel { factor } => {
                write!(f, "{factor} has a single level among these trials")
            }
            Self::EmptyCell { a, b } => {
                write!(f, "no observation for {a} on day {b}: the interaction cannot be estimated")
            }
            Self::NoResidualDf { n, cells } => {
                write!(f, "{n} observations in {cells} cells leave no residual degrees of freedom")
            }
        }
    }
}

pub const TERM_A: &str = "C(Object)";
pub const TERM_B: &str = "C(Day)";
pub const TERM_AB: &str = "C(Object):C(Day)";
pub const TERM_RESIDUAL: &str = "Residual";

fn levels<T: Ord + Clone>(values: &[T]) -> Vec<T> {
    let mut l = values.to_vec();
    l.sort();
    l.dedup();
    l
}

/// Two-way ANOVA of `y` on factors `a` (Object) and `b` (Day), with interaction.
pub fn two_way<A, B>(a: &[A], b: &[B], y: &[f64]) -> Result<AnovaTable, AnovaUnavailable>
where
    A: Ord + Clone + fmt::Display,
    B: Ord + Clone + fmt::Display,
{
    let n = y.len();
    let (la, lb) = (levels(a), levels(b));
    if la.len() < 2 {
        return Err(AnovaUnavailable::OneLevel { factor: "Object" });
    }
    if lb.len() < 2 {
        return Err(AnovaUnavailable::OneLevel { factor: "Day" });
    }
    for ai in &la {
        for bi in &lb {
            if !a.iter().zip(b).any(|(x, z)| x == ai && z == bi) {
                return Err(AnovaUnavailable::EmptyCell { a: ai.to_string(), b: bi.to_string() });
            }
        }
    }
    let cells = la.len() * lb.len();
    if n <= cells {
        return Err(AnovaUnavailable::NoResidualDf { n, cells });
    }
    // Treatment coding: the first level of each factor is the reference.
    let col_a: Vec<Vec<f64>> =
        la[1..].iter().map(|l| a.iter().map(|v| f64::from(u8::from(v == l))).collect()).collect();
    let col_b: Vec<Vec<f64>> =
        lb[1..].iter().map(|l| b.iter().map(|v| f64::from(u8::from(v == l))).collect()).collect();
    let mut col_ab = Vec::new();
    for ca in &col_a {
        for cb in &col_b {
            col_ab.push(ca.iter().zip(cb).map(|(x, z)| x * z).collect::<Vec<f64>>());
        }
    }
    let intercept = vec![1.0; n];
    let design = |parts: &[&[Vec<f64>]]| {
        let mut cols = vec![intercept.clone()];
        for p in parts {
            cols.extend(p.iter().cloned());
        }
        cols
    };
    let fit_a = least_squares(&design(&[&col_a]), y);
    let fit_b = least_squares(&design(&[&col_b]), y);
    let fit_ab = least_squares(&design(&[&col_a, &col_b]), y);
    let fit_full = least_squares(&design(&[&col_a, &col_b, &col_ab]), y);

    let df_resid = (n - fit_full.rank) as f64;
    let mse = fit_full.rss / df_resid;
    let row = |term, ss: f64, df: f64| {
        // Differences of nearly equal sums can come out a hair below zero.
        let ss = ss.max(0.0);
        let f = (ss / df) / mse;
        AnovaRow { term, sum_sq: ss, df, f, p: f_sf(f, df, df_resid) }
    };
    let (da, db) = ((la.len() - 1) as f64, (lb.len() - 1) as f64);
    Ok(AnovaTable {
        rows: vec![
            row(TERM_A, fit_b.rss - fit_ab.rss, da),
            row(TERM_B, fit_a.rss - fit_ab.rss, db),
            row(TERM_AB, fit_ab.rss - fit_full.rss, da * db),
            AnovaRow { term: TERM_RESIDUAL, sum_sq: fit_full.rss, df: df_resid, f: f64::NAN, p: f64::NAN },
        ],
        n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_two_by_two_by_hand() {
        // Cells (a, b): (1,1) = {1, 3}, (1,2) = {5, 7}, (2,1) = {2, 4}, (2,2) = {10, 12}.
        // Grand mean 5.5; A means 4, 7; B means 2.5, 8.5; cell means 2, 6, 3, 11.
        // Balanced, so Type II = Type I: SS(A) = 8·1.5² = 18, SS(B) = 8·3² = 72,
        // SS(AB) = 8·(interaction contrast (2 − 6 − 3 + 11)/4 = 1)² = 8, residual 4·(1 + 1) = 8.
        let a = [1, 1, 1, 1, 2, 2, 2, 2];
        let b = [1, 1, 2, 2, 1, 1, 2, 2];
        let y = [1.0, 3.0, 5.0, 7.0, 2.0, 4.0, 10.0, 12.0];
        let t = two_way(&a, &b, &y).expect("estimable");
        let get = |term| t.row(term).expect("row").clone();
        assert!((get(TERM_A).sum_sq - 18.0).abs() < 1e-12);
        assert!((get(TERM_B).sum_sq - 72.0).abs() < 1e-12);
        assert!((get(TERM_AB).sum_sq - 8.0).abs() < 1e-12);
        assert!((get(TERM_RESIDUAL).sum_sq - 8.0).abs() < 1e-12);
        assert_eq!(get(TERM_RESIDUAL).df, 4.0);
        assert!((get(TERM_A).f - 9.0).abs() < 1e-12);
        // P(F(1,4) > 9) = 0.03995…
        assert!((get(TERM_A).p - 0.039_941_968_071_718_83).abs() < 1e-9, "{}", get(TERM_A).p);
    }

    #[test]
    fn refuses_what_it_cannot_estimate() {
        let a = [1, 1, 2, 2, 2];
        let b = [1, 2, 1, 1, 1];
        let y = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(two_way(&a, &b, &y), Err(AnovaUnavailable::EmptyCell { a: "2".into(), b: "2".into() }));
        assert_eq!(two_way(&[1, 1], &[1, 2], &[1.0, 2.0]), Err(AnovaUnavailable::OneLevel { factor: "Object" }));
        let a = [1, 1, 2, 2];
        let b = [1, 2, 1, 2];
        assert_eq!(two_way(&a, &b, &[1.0, 2.0, 3.0, 4.0]), Err(AnovaUnavailable::NoResidualDf { n: 4, cells: 4 }));
    }
}
