//! File names of recordings: `<trial id>.mcap` for a trial, `run-<UTC time>.mcap` for what is
//! recorded outside trials. Names are made safe for every file system, and never overwrite.

use std::path::{Path, PathBuf};

/// Characters outside `[A-Za-z0-9._-]` become `_`; an empty or dot-only id becomes `trial`.
#[must_use]
pub fn sanitize(id: &str) -> String {
    let s: String = id
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '_' })
        .take(120)
        .collect();
    if s.chars().all(|c| c == '.') { "trial".into() } else { s }
}

/// `YYYYMMDDTHHMMSSZ` of a UNIX time in ns (proleptic Gregorian, UTC).
#[must_use]
pub fn utc_stamp(unix_ns: i64) -> String {
    let secs = unix_ns.div_euclid(1_000_000_000);
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z", rem / 3600, (rem % 3600) / 60, rem % 60)
}

/// Days since 1970-01-01 → (year, month, day), after H. Hinnant's well-known derivation.
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

/// `dir/stem.mcap`, or `dir/stem-2.mcap`, `-3`, … if taken.
#[must_use]
pub fn unique_path(dir: &Path, stem: &str) -> PathBuf {
    let first = dir.join(format!("{stem}.mcap"));
    if !first.exists() {
        return first;
    }
    (2..).map(|n| dir.join(format!("{stem}-{n}.mcap"))).find(|p| !p.exists()).unwrap_or(first)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(sanitize("d1/s2 O3#4"), "d1_s2_O3_4");
        assert_eq!(sanitize(".."), "trial");
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        // 2024-02-29T12:34:56Z
        assert_eq!(utc_stamp(1_709_210_096_000_000_000), "20240229T123456Z");
        let dir = tempfile::tempdir().expect("tempdir");
        let p = unique_path(dir.path(), "t1");
        assert!(p.ends_with("t1.mcap"));
        std::fs::write(&p, b"x").expect("write");
        assert!(unique_path(dir.path(), "t1").ends_with("t1-2.mcap"));
    }
}
