//! A small RFC 4180 reader: comma-separated, optional double quotes (with `""` for a quote
//! inside), LF or CRLF line ends, an optional UTF-8 byte-order mark. Every record keeps the
//! line number it starts on, so that errors can name it.

use crate::error::AnalysisError;

/// One record and the (1-based) line it starts on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    pub line: usize,
    pub fields: Vec<String>,
}

/// Splits `text` into records. Blank lines are skipped.
pub fn parse(text: &str) -> Result<Vec<Record>, AnalysisError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut records = Vec::new();
    let mut fields = Vec::new();
    let mut field = String::new();
    let mut line = 1_usize;
    let mut record_line = 1_usize;
    let mut in_quotes = false;
    let mut quoted_field = false;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if in_quotes {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    field.push('"');
                }
                '"' => in_quotes = false,
                '\n' => {
                    line += 1;
                    field.push('\n');
                }
                _ => field.push(c),
            }
            continue;
        }
        match c {
            '"' if field.trim().is_empty() && !quoted_field => {
                field.clear();
                in_quotes = true;
                quoted_field = true;
            }
            '"' => {
                return Err(AnalysisError::Csv { row: line, reason: "a quote inside an unquoted field".into() });
            }
            ',' => {
                fields.push(std::mem::take(&mut field));
                quoted_field = false;
            }
            '\r' if chars.peek() == Some(&'\n') => {}
            '\n' => {
                fields.push(std::mem::take(&mut field));
                quoted_field = false;
                push_record(&mut records, record_line, std::mem::take(&mut fields));
                line += 1;
                record_line = line;
            }
            _ if quoted_field => {
                if !c.is_whitespace() {
                    return Err(AnalysisError::Csv { row: line, reason: "text after a closing quote".into() });
                }
            }
            _ => field.push(c),
        }
    }
    if in_quotes {
        return Err(AnalysisError::Csv { row: record_line, reason: "a quoted field is never closed".into() });
    }
    if !field.is_empty() || !fields.is_empty() || quoted_field {
        fields.push(field);
        push_record(&mut records, record_line, fields);
    }
    Ok(records)
}

fn push_record(records: &mut Vec<Record>, line: usize, fields: Vec<String>) {
    let blank = fields.iter().all(|f| f.trim().is_empty()) && fields.len() <= 1;
    if !blank {
        records.push(Record { line, fields });
    }
}

/// Quotes a field for output if it needs it.
#[must_use]
pub fn quote(field: &str) -> String {
    if field.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", field.replace('"', "\"\""))
    } else {
        field.to_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quotes_crlf_bom_blank_lines() {
        let r = parse("\u{feff}a,b,c\r\n1,\"x, y\",\"say \"\"hi\"\"\"\r\n\r\n2,,3\n").expect("parses");
        assert_eq!(r.len(), 3);
        assert_eq!(r[0].fields, ["a", "b", "c"]);
        assert_eq!(r[1].fields, ["1", "x, y", "say \"hi\""]);
        assert_eq!(r[2], Record { line: 4, fields: vec!["2".into(), String::new(), "3".into()] });
    }

    #[test]
    fn multiline_field_keeps_its_start_line() {
        let r = parse("a,b\n\"one\ntwo\",3\n4,5").expect("parses");
        assert_eq!(r[1].line, 2);
        assert_eq!(r[1].fields[0], "one\ntwo");
        assert_eq!(r[2].line, 4);
    }

    #[test]
    fn malformed_quotes_are_errors_with_the_line() {
        let e = parse("a,b\n1,\"open\n").expect_err("unclosed");
        assert!(e.to_string().contains("row 2"), "{e}");
        let e = parse("a,b\n1,x\"y\n").expect_err("stray quote");
        assert!(e.to_string().contains("row 2"), "{e}");
        assert_eq!(quote("a,b"), "\"a,b\"");
    }
}
