//! Order statistics of latency samples, shared by the benchmarks.

/// Nearest-rank percentile `p` (0..=1) of nanosecond samples sorted ascending, in ms; NaN
/// when there are none.
pub fn percentile_ms(sorted_ns: &[i64], p: f64) -> f64 {
    if sorted_ns.is_empty() {
        return f64::NAN;
    }
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
    let i = ((sorted_ns.len() - 1) as f64 * p).round() as usize;
    #[allow(clippy::cast_precision_loss)]
    let v = sorted_ns[i] as f64;
    v * 1e-6
}
