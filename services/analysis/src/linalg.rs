//! Ordinary least squares by Householder QR: the residual sum of squares and the rank of a
//! design. Designs here are small (n ≈ 100 trials, ≤ a dozen dummy columns), so a dense QR
//! is exact enough (≈ 1e-13 relative) and needs no library.

/// Residual sum of squares and rank of `y ~ X`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub rss: f64,
    pub rank: usize,
    pub columns: usize,
}

/// Fits `y` on the columns of `x` (each `x[j]` one column of length `y.len()`). A column
/// that is (numerically) a combination of the ones before it adds nothing to the rank.
#[must_use]
pub fn least_squares(x: &[Vec<f64>], y: &[f64]) -> Fit {
    let n = y.len();
    let mut cols: Vec<Vec<f64>> = x.to_vec();
    let mut r = y.to_vec();
    let mut rank = 0_usize;
    for j in 0..cols.len() {
        let original = cols[j].iter().map(|v| v * v).sum::<f64>().sqrt();
        let tail_norm = cols[j][rank..].iter().map(|v| v * v).sum::<f64>().sqrt();
        if rank >= n || tail_norm <= 1e-10 * original.max(1.0) {
            continue;
        }
        // Householder vector v = x + sign(x0)‖x‖e0 on rows rank.., reflecting column j onto e0.
        let alpha = if cols[j][rank] >= 0.0 { -tail_norm } else { tail_norm };
        let mut v: Vec<f64> = cols[j][rank..].to_vec();
        v[0] -= alpha;
        let vnorm2: f64 = v.iter().map(|a| a * a).sum();
        if vnorm2 == 0.0 {
            rank += 1;
            continue;
        }
        let reflect = |target: &mut [f64]| {
            let dot: f64 = v.iter().zip(target.iter()).map(|(a, b)| a * b).sum();
            let scale = 2.0 * dot / vnorm2;
            for (t, a) in target.iter_mut().zip(&v) {
                *t -= scale * a;
            }
        };
        for col in cols.iter_mut().skip(j) {
            reflect(&mut col[rank..]);
        }
        reflect(&mut r[rank..]);
        rank += 1;
    }
    let rss = r[rank.min(n)..].iter().map(|v| v * v).sum();
    Fit { rss, rank, columns: x.len() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_fit() {
        // y = 1 + 2x + e with e = (+0.1, −0.1, −0.1, +0.1): the residuals are orthogonal to
        // [1, x], so the fit is y = 1 + 2x exactly and RSS = 0.04.
        let xs = [0.0, 1.0, 2.0, 3.0];
        let e = [0.1, -0.1, -0.1, 0.1];
        let y: Vec<f64> = xs.iter().zip(e).map(|(x, e)| 1.0 + 2.0 * x + e).collect();
        let fit = least_squares(&[vec![1.0; 4], xs.to_vec()], &y);
        assert_eq!(fit.rank, 2);
        assert!((fit.rss - 0.04).abs() < 1e-12, "{fit:?}");
    }

    #[test]
    fn dependent_columns_do_not_count() {
        let a = vec![1.0, 1.0, 0.0, 0.0];
        let b = vec![0.0, 0.0, 1.0, 1.0];
        let ones = vec![1.0; 4];
        let y = [1.0, 3.0, 5.0, 9.0];
        let fit = least_squares(&[ones, a, b], &y);
        assert_eq!(fit.rank, 2);
        // Group means 2 and 7: RSS = 1 + 1 + 4 + 4.
        assert!((fit.rss - 10.0).abs() < 1e-12, "{fit:?}");
    }
}
