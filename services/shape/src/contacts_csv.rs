//! Reader of contact files: one contact per line, `x,y,z` in metres. Blank lines and lines
//! starting with `#` are skipped, and so is a first line of column names (`x,y,z`).

use std::path::Path;

use crate::error::ShapeError;

/// Parses contact lines. Non-finite values are errors naming the line.
pub fn parse_contacts(text: &str) -> Result<Vec<[f64; 3]>, ShapeError> {
    let mut out = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.trim();
        let lineno = n + 1;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if out.is_empty() && lineno == 1 && fields.iter().all(|f| f.parse::<f64>().is_err()) {
            continue; // header
        }
        if fields.len() != 3 {
            return Err(ShapeError::Parse {
                line: lineno,
                message: format!("expected 3 values x,y,z, got {}", fields.len()),
            });
        }
        let mut p = [0.0; 3];
        for (slot, f) in p.iter_mut().zip(&fields) {
            *slot = f
                .parse::<f64>()
                .map_err(|e| ShapeError::Parse { line: lineno, message: format!("'{f}' is not a number: {e}") })?;
        }
        if !crate::kernel::is_finite3(p) {
            return Err(ShapeError::Parse { line: lineno, message: format!("contact {p:?} is not finite") });
        }
        out.push(p);
    }
    Ok(out)
}

pub fn read_contacts(path: &Path) -> Result<Vec<[f64; 3]>, ShapeError> {
    let text = std::fs::read_to_string(path).map_err(|source| ShapeError::Io { path: path.to_owned(), source })?;
    parse_contacts(&text)
}

/// Rejects sets a reconstruction cannot use: empty, or every point the same.
pub fn check_contact_set(points: &[[f64; 3]]) -> Result<(), ShapeError> {
    let first = *points.first().ok_or(ShapeError::Empty)?;
    if points.len() > 1 && points.iter().all(|p| *p == first) {
        return Err(ShapeError::AllIdentical { count: points.len(), point: first });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_with_header_comments_and_blank_lines() {
        let pts = parse_contacts("x,y,z\n# a comment\n0.1, 0.2,0.3\n\n-1e-2,0,5\n").expect("parses");
        assert_eq!(pts, vec![[0.1, 0.2, 0.3], [-0.01, 0.0, 5.0]]);
    }

    #[test]
    fn bad_lines_name_their_number() {
        for (text, line) in [("0,0,0\n1,2\n", 2), ("0,0,0\n0,nan,0\n", 2), ("inf,0,0\n", 1), ("0,0,0\n0,0,abc\n", 2)] {
            match parse_contacts(text) {
                Err(ShapeError::Parse { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn degenerate_sets_are_rejected() {
        assert!(matches!(check_contact_set(&[]), Err(ShapeError::Empty)));
        assert!(matches!(check_contact_set(&[[1.0, 2.0, 3.0]; 4]), Err(ShapeError::AllIdentical { count: 4, .. })));
        assert!(check_contact_set(&[[1.0, 2.0, 3.0]]).is_ok());
        assert!(check_contact_set(&[[1.0, 2.0, 3.0], [1.0, 2.0, 3.1]]).is_ok());
    }
}
