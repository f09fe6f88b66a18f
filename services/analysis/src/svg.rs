//! A minimal SVG writer: the figures need rectangles, lines, polygons and text, nothing a
//! plotting library would add but fonts and size. Output is deterministic (fixed decimals).

use std::fmt::Write as _;

pub struct Svg {
    width: f64,
    height: f64,
    body: String,
}

/// Escapes text for XML.
#[must_use]
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

impl Svg {
    #[must_use]
    pub fn new(width: f64, height: f64) -> Self {
        Self { width, height, body: String::new() }
    }

    pub fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, style: &str) {
        let _ = writeln!(
            self.body,
            r#"<rect x="{x:.2}" y="{y:.2}" width="{:.2}" height="{:.2}" {style}/>"#,
            w.max(0.0),
            h.max(0.0)
        );
    }

    pub fn line(&mut self, x1: f64, y1: f64, x2: f64, y2: f64, style: &str) {
        let _ = writeln!(self.body, r#"<line x1="{x1:.2}" y1="{y1:.2}" x2="{x2:.2}" y2="{y2:.2}" {style}/>"#);
    }

    pub fn polygon(&mut self, points: &[(f64, f64)], style: &str) {
        let pts: Vec<String> = points.iter().map(|(x, y)| format!("{x:.2},{y:.2}")).collect();
        let _ = writeln!(self.body, r#"<polygon points="{}" {style}/>"#, pts.join(" "));
    }

    /// Text; `anchor` is start, middle or end.
    pub fn text(&mut self, x: f64, y: f64, size: f64, anchor: &str, s: &str) {
        let _ = writeln!(
            self.body,
            r#"<text x="{x:.2}" y="{y:.2}" font-size="{size:.1}" text-anchor="{anchor}" font-family="Helvetica, Arial, sans-serif">{}</text>"#,
            esc(s)
        );
    }

    /// Text with extra attributes (fill, rotation…).
    pub fn text_with(&mut self, x: f64, y: f64, size: f64, anchor: &str, attrs: &str, s: &str) {
        let _ = writeln!(
            self.body,
            r#"<text x="{x:.2}" y="{y:.2}" font-size="{size:.1}" text-anchor="{anchor}" font-family="Helvetica, Arial, sans-serif" {attrs}>{}</text>"#,
            esc(s)
        );
    }

    pub fn comment(&mut self, s: &str) {
        let _ = writeln!(self.body, "<!-- {} -->", s.replace("--", "- -"));
    }

    #[must_use]
    pub fn finish(self, title: &str) -> String {
        format!(
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" viewBox=\"0 0 {w:.0} {h:.0}\">\n<title>{}</title>\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n{}</svg>\n",
            esc(title),
            self.body,
            w = self.width,
            h = self.height
        )
    }
}

/// A tick step of 1, 2 or 5 × 10^k giving about `n` ticks up to `max`, and the axis top
/// (a multiple of the step ≥ `max`).
#[must_use]
pub fn nice_axis(max: f64, n: usize) -> (f64, f64) {
    let max = if max.is_finite() && max > 0.0 { max } else { 1.0 };
    let raw = max / n.max(1) as f64;
    let mag = 10_f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    (step, (max / step).ceil() * step)
}

/// Five colours told apart by most colour-blind readers (Okabe–Ito).
pub const PALETTE: [&str; 5] = ["#0072B2", "#E69F00", "#009E73", "#CC79A7", "#D55E00"];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_and_escaping() {
        assert_eq!(nice_axis(9.3, 5), (2.0, 10.0));
        assert_eq!(nice_axis(0.7, 4), (0.2, 0.8));
        assert_eq!(nice_axis(0.0, 4).1, 1.0);
        assert_eq!(esc("a<b&c"), "a&lt;b&amp;c");
        let mut s = Svg::new(10.0, 10.0);
        s.text(1.0, 2.0, 8.0, "start", "x > y");
        let out = s.finish("t");
        assert!(out.starts_with("<?xml") && out.contains("x &gt; y") && out.trim_end().ends_with("</svg>"));
    }
}
