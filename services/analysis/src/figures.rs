//! The paper's figures as SVG.
//!
//! - Fig. 4: per object (rows) and session (columns), the target footprint (dashed black)
//!   and the outline of the object as placed in each successful trial, one colour per
//!   repetition. Failed trials are omitted, as in the paper (their count is printed in the
//!   panel). Needs the optional columns `placed_dx_cm`, `placed_dy_cm`, `placed_yaw_deg`
//!   (the placed footprint's centre and yaw in the target's frame); without them only the
//!   targets are drawn, with a note saying so.
//! - Fig. 5: per object, for each session, the mean ± std of the position error (blue, cm)
//!   and orientation error (green, deg) over successful trials, and the number of failures
//!   (red, right axis).

use crate::{
    describe::{Group, per_session},
    svg::{PALETTE, Svg, nice_axis},
    trials::{Object, Trials},
};

const POSITION_COLOUR: &str = "#1f77b4";
const ORIENTATION_COLOUR: &str = "#2ca02c";
const FAILURE_COLOUR: &str = "#d62728";

fn session_label(day: u32, session: u32) -> String {
    format!("D{day} S{session}")
}

/// Corners of a `length × width` rectangle centred at (cx, cy), rotated by `yaw_deg`.
fn footprint(cx: f64, cy: f64, (length, width): (f64, f64), yaw_deg: f64) -> [(f64, f64); 4] {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    let (hl, hw) = (length / 2.0, width / 2.0);
    [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)].map(|(x, y)| (cx + c * x - s * y, cy + s * x + c * y))
}

/// Fig. 4.
#[must_use]
pub fn fig4(trials: &Trials) -> String {
    let objects = trials.objects();
    let sessions = trials.sessions();
    let placed: Vec<_> = trials.trials.iter().filter(|t| t.success && t.placement.is_some()).collect();
    // Half the side of every panel, cm: room for the target and every placed outline.
    let mut half_cm: f64 = 12.0;
    for t in &placed {
        if let Some(p) = t.placement {
            let (l, w) = t.object.footprint_cm();
            let reach = p.dx_cm.abs().max(p.dy_cm.abs()) + 0.5 * l.hypot(w);
            half_cm = half_cm.max(reach);
        }
    }
    let half_cm = (half_cm / 5.0).ceil() * 5.0;
    let panel = 170.0;
    let (left, top, gap) = (60.0, 50.0, 14.0);
    let width = left + sessions.len() as f64 * (panel + gap) + 20.0;
    let height = top + objects.len() as f64 * (panel + gap) + 70.0;
    let mut svg = Svg::new(width, height);
    svg.text(width / 2.0, 22.0, 14.0, "middle", "Placed object outlines against the target, per object and session");
    for (j, (day, session)) in sessions.iter().enumerate() {
        let x = left + j as f64 * (panel + gap) + panel / 2.0;
        svg.text(x, top - 10.0, 11.0, "middle", &session_label(*day, *session));
    }
    let scale = panel / (2.0 * half_cm);
    for (i, object) in objects.iter().enumerate() {
        let y0 = top + i as f64 * (panel + gap);
        svg.text_with(left - 30.0, y0 + panel / 2.0 + 4.0, 13.0, "middle", r#"font-weight="bold""#, object.as_str());
        for (j, (day, session)) in sessions.iter().enumerate() {
            let x0 = left + j as f64 * (panel + gap);
            let (cx, cy) = (x0 + panel / 2.0, y0 + panel / 2.0);
            let to_px = |(x, y): (f64, f64)| (cx + x * scale, cy - y * scale);
            svg.rect(x0, y0, panel, panel, r##"fill="#fafafa" stroke="#999" stroke-width="0.8""##);
            svg.line(x0, cy, x0 + panel, cy, r##"stroke="#ddd" stroke-width="0.6""##);
            svg.line(cx, y0, cx, y0 + panel, r##"stroke="#ddd" stroke-width="0.6""##);
            let target = footprint(0.0, 0.0, object.footprint_cm(), 0.0).map(to_px);
            svg.polygon(&target, r#"fill="none" stroke="black" stroke-width="1.4" stroke-dasharray="5,3""#);
            let in_panel: Vec<_> = trials
                .trials
                .iter()
                .filter(|t| t.object == *object && t.day == *day && t.session == *session)
                .collect();
            for t in in_panel.iter().filter(|t| t.success) {
                let Some(p) = t.placement else { continue };
                let colour = PALETTE[(t.repetition as usize).saturating_sub(1) % PALETTE.len()];
                let outline = footprint(p.dx_cm, p.dy_cm, object.footprint_cm(), p.yaw_deg).map(to_px);
                svg.polygon(&outline, &format!(r#"fill="none" stroke="{colour}" stroke-width="1.5""#));
            }
            let failed = in_panel.iter().filter(|t| !t.success).count();
            if failed > 0 {
                let label = if failed == 1 { "1 failed".to_owned() } else { format!("{failed} failed") };
                svg.text_with(x0 + panel - 4.0, y0 + 13.0, 9.5, "end", &format!(r#"fill="{FAILURE_COLOUR}""#), &label);
            }
        }
    }
    // Scale bar and legend.
    let legend_y = top + objects.len() as f64 * (panel + gap) + 12.0;
    let bar_cm = (half_cm / 2.0).round().max(1.0);
    svg.line(left, legend_y, left + bar_cm * scale, legend_y, r#"stroke="black" stroke-width="2""#);
    svg.text(left + bar_cm * scale / 2.0, legend_y + 14.0, 10.0, "middle", &format!("{bar_cm:.0} cm"));
    let mut lx = left + bar_cm * scale + 40.0;
    svg.line(lx, legend_y, lx + 24.0, legend_y, r#"stroke="black" stroke-width="1.4" stroke-dasharray="5,3""#);
    svg.text(lx + 28.0, legend_y + 4.0, 10.0, "start", "target");
    lx += 80.0;
    for (k, colour) in PALETTE.iter().enumerate() {
        svg.line(lx, legend_y, lx + 24.0, legend_y, &format!(r#"stroke="{colour}" stroke-width="2""#));
        svg.text(lx + 28.0, legend_y + 4.0, 10.0, "start", &format!("repetition {}", k + 1));
        lx += 95.0;
    }
    if placed.is_empty() {
        svg.text_with(
            left,
            legend_y + 36.0,
            10.0,
            "start",
            r##"fill="#a00""##,
            "The trials file has no placement columns (placed_dx_cm, placed_dy_cm, placed_yaw_deg): only the targets are drawn.",
        );
    }
    svg.finish("Fig. 4: pick-and-place results")
}

#[allow(clippy::too_many_arguments)] // one bar: its geometry, value, spread and style, all plain numbers
fn bar_with_error(svg: &mut Svg, x: f64, w: f64, base_y: f64, px_per_unit: f64, mean: f64, std: f64, colour: &str) {
    if !mean.is_finite() {
        return;
    }
    let h = mean * px_per_unit;
    svg.rect(x, base_y - h, w, h, &format!(r#"fill="{colour}""#));
    if std.is_finite() && std > 0.0 {
        let (cx, lo, hi) =
            (x + w / 2.0, base_y - (mean - std).max(0.0) * px_per_unit, base_y - (mean + std) * px_per_unit);
        svg.line(cx, lo, cx, hi, r#"stroke="black" stroke-width="1""#);
        svg.line(cx - w / 4.0, hi, cx + w / 4.0, hi, r#"stroke="black" stroke-width="1""#);
        svg.line(cx - w / 4.0, lo, cx + w / 4.0, lo, r#"stroke="black" stroke-width="1""#);
    }
}

/// Fig. 5.
#[must_use]
pub fn fig5(trials: &Trials) -> String {
    let objects = trials.objects();
    let groups: Vec<(Object, Vec<Group>)> = objects.iter().map(|&o| (o, per_session(trials, o))).collect();
    let sessions = trials.sessions().len().max(1);
    let top_value = groups
        .iter()
        .flat_map(|(_, gs)| gs.iter())
        .flat_map(|g| [&g.position_cm, &g.orientation_deg])
        .map(|s| s.mean + if s.std.is_finite() { s.std } else { 0.0 })
        .filter(|v| v.is_finite())
        .fold(0.0_f64, f64::max);
    let (step, axis_top) = nice_axis(top_value, 5);
    let max_trials = groups.iter().flat_map(|(_, gs)| gs.iter()).map(|g| g.trials).max().unwrap_or(1).max(1);
    let (fail_step, fail_top) = {
        let (s, t) = nice_axis(max_trials as f64, 5);
        (s.max(1.0).round(), t.max(1.0).round())
    };
    let plot_w = (sessions as f64 * 56.0).max(180.0);
    let (plot_h, left, top, gap) = (220.0, 60.0, 50.0, 90.0);
    let width = left + objects.len() as f64 * (plot_w + gap) + 10.0;
    let height = top + plot_h + 90.0;
    let mut svg = Svg::new(width, height);
    svg.text(width / 2.0, 22.0, 14.0, "middle", "Pick-and-place errors and failures per session");
    let px_per_unit = plot_h / axis_top;
    let px_per_failure = plot_h / fail_top;
    for (i, (object, gs)) in groups.iter().enumerate() {
        let x0 = left + i as f64 * (plot_w + gap);
        let base = top + plot_h;
        svg.text_with(x0 + plot_w / 2.0, top - 12.0, 13.0, "middle", r#"font-weight="bold""#, object.as_str());
        svg.line(x0, top, x0, base, r#"stroke="black" stroke-width="1""#);
        svg.line(x0, base, x0 + plot_w, base, r#"stroke="black" stroke-width="1""#);
        svg.line(x0 + plot_w, top, x0 + plot_w, base, &format!(r#"stroke="{FAILURE_COLOUR}" stroke-width="1""#));
        let mut v = 0.0;
        while v <= axis_top + step * 1e-9 {
            let y = base - v * px_per_unit;
            svg.line(x0 - 4.0, y, x0, y, r#"stroke="black" stroke-width="1""#);
            svg.line(x0, y, x0 + plot_w, y, r##"stroke="#eee" stroke-width="0.6""##);
            svg.text(x0 - 6.0, y + 3.5, 9.5, "end", &trim_number(v));
            v += step;
        }
        let mut f = 0.0;
        while f <= fail_top + 1e-9 {
            let y = base - f * px_per_failure;
            svg.line(x0 + plot_w, y, x0 + plot_w + 4.0, y, &format!(r#"stroke="{FAILURE_COLOUR}" stroke-width="1""#));
            svg.text_with(
                x0 + plot_w + 6.0,
                y + 3.5,
                9.5,
                "start",
                &format!(r#"fill="{FAILURE_COLOUR}""#),
                &trim_number(f),
            );
            f += fail_step;
        }
        let slot = plot_w / gs.len().max(1) as f64;
        let bar = slot / 4.5;
        for (k, g) in gs.iter().enumerate() {
            let sx = x0 + k as f64 * slot + (slot - 3.0 * bar) / 2.0;
            bar_with_error(
                &mut svg,
                sx,
                bar,
                base,
                px_per_unit,
                g.position_cm.mean,
                g.position_cm.std,
                POSITION_COLOUR,
            );
            bar_with_error(
                &mut svg,
                sx + bar,
                bar,
                base,
                px_per_unit,
                g.orientation_deg.mean,
                g.orientation_deg.std,
                ORIENTATION_COLOUR,
            );
            let fh = g.failures as f64 * px_per_failure;
            svg.rect(sx + 2.0 * bar, base - fh, bar, fh, &format!(r#"fill="{FAILURE_COLOUR}""#));
            if let (Some(day), Some(session)) = (g.day, g.session) {
                svg.text(x0 + (k as f64 + 0.5) * slot, base + 14.0, 9.5, "middle", &session_label(day, session));
            }
        }
        svg.text_with(
            x0 - 40.0,
            top + plot_h / 2.0,
            10.0,
            "middle",
            &format!(r#"transform="rotate(-90 {:.2} {:.2})""#, x0 - 40.0, top + plot_h / 2.0),
            "d [cm], α [deg]",
        );
        svg.text_with(
            x0 + plot_w + 30.0,
            top + plot_h / 2.0,
            10.0,
            "middle",
            &format!(
                r#"fill="{FAILURE_COLOUR}" transform="rotate(90 {:.2} {:.2})""#,
                x0 + plot_w + 30.0,
                top + plot_h / 2.0
            ),
            "failures",
        );
    }
    let ly = top + plot_h + 45.0;
    let mut lx = left;
    for (colour, label) in [
        (POSITION_COLOUR, "position error d (mean ± std, successful trials)"),
        (ORIENTATION_COLOUR, "orientation error α (mean ± std)"),
        (FAILURE_COLOUR, "failed attempts"),
    ] {
        svg.rect(lx, ly - 9.0, 12.0, 12.0, &format!(r#"fill="{colour}""#));
        svg.text(lx + 16.0, ly + 1.0, 10.0, "start", label);
        lx += 16.0 + 6.0 * label.len() as f64 + 20.0;
    }
    svg.finish("Fig. 5: pick-and-place errors")
}

fn trim_number(v: f64) -> String {
    let s = format!("{v:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprints_rotate_about_their_centre() {
        let f = footprint(1.0, 2.0, (4.0, 2.0), 90.0);
        assert!((f[0].0 - 2.0).abs() < 1e-12 && (f[0].1 - 0.0).abs() < 1e-12, "{f:?}");
        let sum = f.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
        assert!((sum.0 / 4.0 - 1.0).abs() < 1e-12 && (sum.1 / 4.0 - 2.0).abs() < 1e-12);
    }

    #[test]
    fn figures_draw_one_outline_per_placed_success() {
        let text = "day,session,object,repetition,success,position_error_cm,orientation_error_deg,completion_time_s,placed_dx_cm,placed_dy_cm,placed_yaw_deg\n\
                    1,1,O1,1,1,2,4,10,1,1,3\n1,1,O1,2,0,,,,,,\n2,2,O2,1,1,1,1,1,-1,0.5,-2\n2,2,O1,1,1,1,1,1,0,0,0\n1,1,O2,1,1,3,3,3,0.2,0.1,1\n";
        let trials = crate::trials::parse(text).expect("valid");
        let svg = fig4(&trials);
        // 4 panels' targets + 4 placed outlines.
        assert_eq!(svg.matches("<polygon").count(), 8, "{svg}");
        assert!(svg.contains("1 failed"));
        assert!(!svg.contains("no placement columns"));
        let svg5 = fig5(&trials);
        assert!(svg5.contains("D2 S2") && svg5.contains(FAILURE_COLOUR));
    }
}
