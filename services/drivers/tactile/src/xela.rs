//! The XELA server's stream format, both ways: what a XELA server (or the twin's emulation of
//! one) sends over its WebSocket, and how a client reads it.
//!
//! Every message is a JSON object with a `message` field: the string `"Welcome"` first, then
//! a frame counter. Sensors are the members with numeric keys `"1"`, `"2"`, …; each has
//! `time` (UNIX seconds of the reading), `sensor` (its key again), `model`, `taxels` (count)
//! and `data`: comma-separated hex values X,Y,Z per taxel, row by row (raw ≈ 32000 at rest on
//! a uSkin), optionally `calibrated`: a flat list of forces (N) in the same layout.
//!
//! Reading never panics: bad JSON, a missing or mistyped field, a taxel count that does not
//! match the data, or a value that is not a 16-bit hex number is a typed error, per sensor
//! where possible, so one broken sensor does not hide the others.

use std::fmt::Write as _;

use serde_json::{Map, Value};

/// Largest message accepted (a 4×4 × 4-sensor frame is about 2 kB).
pub const MAX_MESSAGE_BYTES: usize = 256 << 10;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum XelaError {
    #[error("message of {0} bytes is larger than the limit")]
    TooLarge(usize),
    #[error("not JSON: {0}")]
    Json(String),
    #[error("not a XELA message: {0}")]
    Shape(String),
    #[error("sensor {key}: {reason}")]
    Sensor { key: String, reason: String },
}

/// One sensor's reading in a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorReading {
    /// The numeric key ("1" → 1).
    pub key: u32,
    pub model: String,
    /// When the reading was taken, UNIX seconds (0 when the server did not say).
    pub time_s: f64,
    /// Raw X, Y, Z per taxel, row by row.
    pub raw: Vec<[u16; 3]>,
    /// Forces the server calibrated itself, same layout (N), when present.
    pub calibrated: Option<Vec<[f64; 3]>>,
}

/// A sensor as the welcome message announces it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorInfo {
    pub key: u32,
    pub model: String,
    pub taxels: usize,
}

/// A parsed message.
#[derive(Debug, Clone, PartialEq)]
pub enum XelaMessage {
    Welcome {
        sensors: Vec<SensorInfo>,
    },
    Frame {
        number: u64,
        sensors: Vec<SensorReading>,
        /// Sensors of this frame that did not parse (the others are still usable).
        errors: Vec<XelaError>,
    },
}

fn sensor_err(key: &str, reason: impl Into<String>) -> XelaError {
    XelaError::Sensor { key: key.chars().take(16).collect(), reason: reason.into() }
}

fn numeric_members(obj: &Map<String, Value>) -> impl Iterator<Item = (u32, &String, &Value)> {
    obj.iter().filter_map(|(k, v)| k.parse::<u32>().ok().map(|n| (n, k, v)))
}

fn parse_hex_list(key: &str, data: &str, taxels: usize) -> Result<Vec<[u16; 3]>, XelaError> {
    let values: Vec<&str> = if data.trim().is_empty() { Vec::new() } else { data.split(',').collect() };
    if values.len() != 3 * taxels {
        return Err(sensor_err(key, format!("{} values for {taxels} taxels (expected {})", values.len(), 3 * taxels)));
    }
    let mut out = Vec::with_capacity(taxels);
    for chunk in values.chunks_exact(3) {
        let mut t = [0u16; 3];
        for (axis, v) in chunk.iter().enumerate() {
            let v = v.trim();
            if v.is_empty() || v.len() > 4 {
                return Err(sensor_err(
                    key,
                    format!("`{}` is not a 16-bit hex value", v.chars().take(12).collect::<String>()),
                ));
            }
            t[axis] = u16::from_str_radix(v, 16).map_err(|_| sensor_err(key, format!("`{v}` is not a hex value")))?;
        }
        out.push(t);
    }
    Ok(out)
}

fn parse_sensor(key_num: u32, key: &str, v: &Value) -> Result<SensorReading, XelaError> {
    let obj = v.as_object().ok_or_else(|| sensor_err(key, "not an object"))?;
    let taxels = obj.get("taxels").and_then(Value::as_u64).ok_or_else(|| sensor_err(key, "no taxel count"))?;
    let taxels = usize::try_from(taxels)
        .ok()
        .filter(|n| *n > 0 && *n <= 1024)
        .ok_or_else(|| sensor_err(key, format!("taxel count {taxels} out of 1..=1024")))?;
    let data = obj.get("data").and_then(Value::as_str).ok_or_else(|| sensor_err(key, "no `data` string"))?;
    let raw = parse_hex_list(key, data, taxels)?;
    let time_s = match obj.get("time") {
        None => 0.0,
        Some(t) => t.as_f64().filter(|t| t.is_finite()).ok_or_else(|| sensor_err(key, "`time` is not a number"))?,
    };
    let model = obj.get("model").and_then(Value::as_str).unwrap_or("unknown").chars().take(32).collect();
    let calibrated = match obj.get("calibrated") {
        None | Some(Value::Null) => None,
        Some(Value::Array(a)) => {
            if a.len() != 3 * taxels {
                return Err(sensor_err(key, format!("{} calibrated values for {taxels} taxels", a.len())));
            }
            let flat: Option<Vec<f64>> = a.iter().map(|x| x.as_f64().filter(|f| f.is_finite())).collect();
            let flat = flat.ok_or_else(|| sensor_err(key, "calibrated values must be finite numbers"))?;
            Some(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
        }
        Some(_) => return Err(sensor_err(key, "`calibrated` is not a list")),
    };
    Ok(SensorReading { key: key_num, model, time_s, raw, calibrated })
}

/// Parses one WebSocket text message.
pub fn parse(text: &str) -> Result<XelaMessage, XelaError> {
    if text.len() > MAX_MESSAGE_BYTES {
        return Err(XelaError::TooLarge(text.len()));
    }
    let v: Value = serde_json::from_str(text).map_err(|e| XelaError::Json(e.to_string()))?;
    let obj = v.as_object().ok_or_else(|| XelaError::Shape("not a JSON object".into()))?;
    match obj.get("message") {
        Some(Value::String(s)) if s == "Welcome" => {
            let mut sensors: Vec<SensorInfo> = numeric_members(obj)
                .filter_map(|(key, _, v)| {
                    let o = v.as_object()?;
                    Some(SensorInfo {
                        key,
                        model: o.get("model").and_then(Value::as_str).unwrap_or("unknown").chars().take(32).collect(),
                        taxels: o
                            .get("taxels")
                            .and_then(Value::as_u64)
                            .and_then(|n| usize::try_from(n).ok())
                            .unwrap_or(0),
                    })
                })
                .collect();
            sensors.sort_by_key(|s| s.key);
            Ok(XelaMessage::Welcome { sensors })
        }
        Some(n) if n.as_u64().is_some() => {
            let number = n.as_u64().unwrap_or(0);
            let mut sensors = Vec::new();
            let mut errors = Vec::new();
            for (key_num, key, v) in numeric_members(obj) {
                match parse_sensor(key_num, key, v) {
                    Ok(s) => sensors.push(s),
                    Err(e) => errors.push(e),
                }
            }
            sensors.sort_by_key(|s| s.key);
            if sensors.is_empty() && errors.is_empty() {
                return Err(XelaError::Shape("a frame without sensors".into()));
            }
            Ok(XelaMessage::Frame { number, sensors, errors })
        }
        Some(other) => {
            Err(XelaError::Shape(format!("`message` is {}", other.to_string().chars().take(32).collect::<String>())))
        }
        None => Err(XelaError::Shape("no `message` field".into())),
    }
}

/// One sensor to encode.
#[derive(Debug, Clone, Copy)]
pub struct SensorOut<'a> {
    pub key: u32,
    pub model: &'a str,
    pub time_s: f64,
    pub raw: &'a [[u16; 3]],
    pub calibrated: Option<&'a [[f64; 3]]>,
}

fn push_json_str(out: &mut String, s: &str) {
    out.push_str(&Value::String(s.to_owned()).to_string());
}

fn push_f64(out: &mut String, v: f64) {
    if v.is_finite() {
        let _ = write!(out, "{v}");
    } else {
        out.push('0');
    }
}

/// The welcome message for `sensors` (key, model, taxel count).
#[must_use]
pub fn encode_welcome(sensors: &[SensorInfo], time_s: f64) -> String {
    let mut out = String::from("{\"message\":\"Welcome\",\"time\":");
    push_f64(&mut out, time_s);
    let _ = write!(out, ",\"sensors\":{}", sensors.len());
    for s in sensors {
        let _ = write!(out, ",\"{}\":{{\"sensor\":\"{}\",\"model\":", s.key, s.key);
        push_json_str(&mut out, &s.model);
        let _ = write!(out, ",\"taxels\":{}}}", s.taxels);
    }
    out.push('}');
    out
}

/// A frame, written into `out` (cleared first) so that a server can reuse one buffer.
pub fn encode_frame(out: &mut String, number: u64, time_s: f64, sensors: &[SensorOut<'_>]) {
    out.clear();
    let _ = write!(out, "{{\"message\":{number},\"time\":");
    push_f64(out, time_s);
    let _ = write!(out, ",\"sensors\":{}", sensors.len());
    for s in sensors {
        let _ = write!(out, ",\"{}\":{{\"time\":", s.key);
        push_f64(out, s.time_s);
        let _ = write!(out, ",\"sensor\":\"{}\",\"model\":", s.key);
        push_json_str(out, s.model);
        let _ = write!(out, ",\"taxels\":{},\"data\":\"", s.raw.len());
        for (i, t) in s.raw.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            let _ = write!(out, "{:04X},{:04X},{:04X}", t[0], t[1], t[2]);
        }
        out.push('"');
        if let Some(c) = s.calibrated {
            out.push_str(",\"calibrated\":[");
            for (i, v) in c.iter().flatten().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                push_f64(out, (v * 1e4).round() / 1e4);
            }
            out.push(']');
        }
        out.push('}');
    }
    out.push('}');
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() {
        let raw = [[32000u16, 31000, 33000], [0, 0xFFFF, 0x7D00]];
        let cal = [[0.1, -0.2, 1.5], [0.0, 0.0, 0.0]];
        let mut out = String::new();
        encode_frame(
            &mut out,
            42,
            1.5,
            &[
                SensorOut { key: 2, model: "uSPa22", time_s: 1.25, raw: &raw, calibrated: Some(&cal) },
                SensorOut { key: 1, model: "uSPa22", time_s: 1.25, raw: &raw, calibrated: None },
            ],
        );
        let XelaMessage::Frame { number, sensors, errors } = parse(&out).expect("parses") else {
            panic!("not a frame")
        };
        assert_eq!(number, 42);
        assert!(errors.is_empty());
        assert_eq!(sensors.len(), 2);
        assert_eq!(sensors[0].key, 1, "sorted by key");
        assert_eq!(sensors[1].raw, raw.to_vec());
        assert_eq!(sensors[1].calibrated.as_deref(), Some(&cal[..]));
        assert!((sensors[1].time_s - 1.25).abs() < 1e-12);
        assert!(out.contains("\"data\":\"7D00,7918,80E8,0000,FFFF,7D00\""), "{out}");
    }

    #[test]
    fn welcome_round_trips() {
        let s = vec![
            SensorInfo { key: 1, model: "uSPa44".into(), taxels: 16 },
            SensorInfo { key: 2, model: "uSPa44".into(), taxels: 16 },
        ];
        assert_eq!(parse(&encode_welcome(&s, 0.0)), Ok(XelaMessage::Welcome { sensors: s }));
    }

    #[test]
    fn a_frame_as_a_xela_server_writes_it_parses() {
        let text = r#"{"message": 7, "time": 1700000000.5, "sensors": 1,
            "1": {"time": 1700000000.4, "sensor": "1", "model": "uSPa22", "taxels": 4,
                  "data": "7d00,7d01,7d02,7d03,7d04,7d05,7d06,7d07,7d08,7d09,7d0a,7d0b"}}"#;
        let XelaMessage::Frame { sensors, .. } = parse(text).expect("parses") else { panic!("frame") };
        assert_eq!(sensors[0].raw[3], [0x7d09, 0x7d0a, 0x7d0b]);
    }

    #[test]
    fn malformed_input_is_an_error_never_a_panic() {
        for bad in [
            "",
            "not json",
            "[1,2]",
            "{}",
            r#"{"message": "Hello"}"#,
            r#"{"message": 3}"#,
            r#"{"message": -1, "1": {}}"#,
            "{\"message\": 1, \"1\": 5}",
        ] {
            assert!(
                parse(bad).is_err()
                    || matches!(parse(bad), Ok(XelaMessage::Frame { ref errors, .. }) if !errors.is_empty()),
                "{bad}"
            );
        }
        let cases = [
            r#"{"message": 1, "1": {"taxels": 2, "data": "1,2,3"}}"#,
            r#"{"message": 1, "1": {"taxels": 1, "data": "1,2,xyz"}}"#,
            r#"{"message": 1, "1": {"taxels": 1, "data": "1,2,12345"}}"#,
            r#"{"message": 1, "1": {"taxels": 1}}"#,
            r#"{"message": 1, "1": {"taxels": 0, "data": ""}}"#,
            r#"{"message": 1, "1": {"taxels": 1, "data": "1,2,3", "calibrated": [1, "a", 3]}}"#,
            r#"{"message": 1, "1": {"taxels": 1, "data": "1,2,3", "time": "now"}}"#,
        ];
        for bad in cases {
            let Ok(XelaMessage::Frame { sensors, errors, .. }) = parse(bad) else { panic!("{bad}") };
            assert!(sensors.is_empty() && errors.len() == 1, "{bad}");
        }
        // One broken sensor does not hide the good one.
        let mixed = r#"{"message": 1, "1": {"taxels": 1, "data": "1,2,3"}, "2": {"taxels": 1, "data": "zz"}}"#;
        let Ok(XelaMessage::Frame { sensors, errors, .. }) = parse(mixed) else { panic!("mixed") };
        assert_eq!((sensors.len(), errors.len()), (1, 1));
        assert!(matches!(parse(&"x".repeat(MAX_MESSAGE_BYTES + 1)), Err(XelaError::TooLarge(_))));
    }
}
