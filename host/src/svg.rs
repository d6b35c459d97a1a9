//! Dependency-free SVG plot of demonstrations, reproductions and frames.
//!
//! Two panels side by side: the top view (x right, y up) and the side view
//! (x right, z up), both at the same metre scale with equal aspect, so
//! distances can be compared by eye across panels and axes. Segment classes
//! use the colours of the paper's Fig. 1 (object red, transfer blue, blend
//! green); the demonstration is drawn thick and solid underneath, the
//! reproductions thinner, dashed and lighter per index on top, so both stay
//! visible where they coincide.
//!
//! Points or frames with non-finite or absurd coordinates (beyond
//! ±[`MAX_COORD`] m) are skipped (a skipped point breaks its line), so the
//! output never contains `NaN`.

use std::fmt::Write as _;
use std::io;
use std::path::Path;

use crate::atomic::write_atomic;

/// What to plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// Title above the views.
    pub title: String,
    /// The trajectories.
    pub series: Vec<Series>,
    /// The coordinate frames.
    pub frames: Vec<FrameGlyph>,
}

/// One trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Name in the legend.
    pub label: String,
    /// Positions in metres.
    pub points: Vec<[f64; 3]>,
    /// Class of each point, one per point. The line from point i to i+1 is
    /// drawn in point i's class, so the colour changes exactly at the first
    /// point of a new class. Missing entries count as
    /// [`SegmentClass::Transfer`], extra ones are ignored.
    pub classes: Vec<SegmentClass>,
    /// How the line is drawn.
    pub style: LineStyle,
}

/// Segment class of a trajectory point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentClass {
    /// Rigid with an object.
    Object,
    /// The transfer between two objects.
    Transfer,
    /// Mapped by two frames, or blended between transfer and object.
    Blend,
}

/// Demonstration (thick, solid) or the n-th reproduction (thinner, dashed,
/// lighter with growing n).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineStyle {
    /// The demonstration.
    Demonstration,
    /// The reproduction with this 0-based index.
    Reproduction(usize),
}

/// A coordinate frame drawn as an RGB axis triad.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameGlyph {
    /// Name in the legend.
    pub label: String,
    /// Metres.
    pub origin: [f64; 3],
    /// Columns are the frame's x, y, z axes in world coordinates
    /// (`rotation[row][column]`).
    pub rotation: [[f64; 3]; 3],
    /// Hull radius in metres, drawn as a dashed circle.
    pub radius: Option<f64>,
    /// How the line is drawn.
    pub style: LineStyle,
}

/// Coordinates beyond this (metres) are treated as garbage and skipped; they
/// would squash everything else into a dot.
pub const MAX_COORD: f64 = 1e6;

const OBJECT_COLOUR: &str = "#d62728";
const TRANSFER_COLOUR: &str = "#1f77b4";
const BLEND_COLOUR: &str = "#2ca02c";
/// Triad axes: plain RGB, slightly darker than the segment colours so the
/// two do not read as the same thing.
const AXIS_COLOURS: [&str; 3] = ["#e00000", "#00a000", "#0000e0"];
const NEUTRAL: &str = "#333333";

const WIDTH: f64 = 1400.0;
const OUTER: f64 = 20.0;
/// Room left of each panel for tick labels and the axis name.
const AXIS_LEFT: f64 = 64.0;
/// Room below each panel for tick labels and the axis name.
const AXIS_BOTTOM: f64 = 46.0;
const TITLE_H: f64 = 40.0;
const PANEL_TITLE_H: f64 = 24.0;
const GAP: f64 = 24.0;
const PANEL_W: f64 = (WIDTH - 2.0 * OUTER - 2.0 * AXIS_LEFT - GAP) / 2.0;
const MIN_PANEL_H: f64 = 240.0;
const MAX_PANEL_H: f64 = 560.0;
/// Data keep this distance from the panel border, so triads and labels at
/// the extremes stay inside.
const INNER_PAD: f64 = 36.0;
/// A flat or single-point extent is widened to this (metres) so the scale
/// stays finite.
const MIN_SPAN: f64 = 0.1;
const TICK_PX: f64 = 80.0;
const TRIAD_PX: f64 = 26.0;
const LEGEND_ROW_H: f64 = 22.0;
const CHAR_W: f64 = 6.8;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum View {
    Top,
    Side,
}

impl View {
    /// World axis shown vertically.
    fn vertical(self) -> usize {
        match self {
            View::Top => 1,
            View::Side => 2,
        }
    }

    fn index(self) -> usize {
        match self {
            View::Top => 0,
            View::Side => 1,
        }
    }
}

/// Pixel geometry shared by both panels.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    /// Pixels per metre, both axes, both panels.
    scale: f64,
    /// World coordinate at the panel's left (x) or bottom (y, z) edge.
    lo: [f64; 3],
    panel_h: f64,
    /// Left edge of each panel.
    panel_left: [f64; 2],
    panel_top: f64,
    legend_top: f64,
    height: f64,
}

impl Layout {
    fn map(&self, view: View, p: [f64; 3]) -> (f64, f64) {
        let v = view.vertical();
        (
            self.panel_left[view.index()] + (p[0] - self.lo[0]) * self.scale,
            self.panel_top + self.panel_h - (p[v] - self.lo[v]) * self.scale,
        )
    }
}

fn usable(p: &[f64; 3]) -> bool {
    p.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORD)
}

fn usable_radius(r: Option<f64>) -> Option<f64> {
    r.filter(|r| r.is_finite() && *r > 0.0 && *r <= MAX_COORD)
}

fn layout(plot: &Plot, legend_rows: usize) -> Layout {
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    let mut include = |p: [f64; 3], r: f64| {
        for k in 0..3 {
            min[k] = min[k].min(p[k] - r);
            max[k] = max[k].max(p[k] + r);
        }
    };
    for s in &plot.series {
        for p in s.points.iter().filter(|p| usable(p)) {
            include(*p, 0.0);
        }
    }
    for f in plot.frames.iter().filter(|f| usable(&f.origin)) {
        include(f.origin, usable_radius(f.radius).unwrap_or(0.0));
    }

    // Nothing usable: an arbitrary metre cube around the origin.
    let any = min[0] <= max[0];
    let mut centre = [0.0; 3];
    let mut span = [1.0; 3];
    if any {
        for k in 0..3 {
            centre[k] = 0.5 * (min[k] + max[k]);
            span[k] = (max[k] - min[k]).max(MIN_SPAN);
        }
    }

    let inner_w = PANEL_W - 2.0 * INNER_PAD;
    let wanted_h = inner_w / span[0] * span[1].max(span[2]) + 2.0 * INNER_PAD;
    let panel_h = wanted_h.clamp(MIN_PANEL_H, MAX_PANEL_H);
    let inner_h = panel_h - 2.0 * INNER_PAD;
    let scale = (inner_w / span[0])
        .min(inner_h / span[1])
        .min(inner_h / span[2]);

    // Centre the data; the panel then shows more than the data range along
    // the non-limiting axes, at the same scale.
    let lo = [
        centre[0] - 0.5 * PANEL_W / scale,
        centre[1] - 0.5 * panel_h / scale,
        centre[2] - 0.5 * panel_h / scale,
    ];
    let panel_top = TITLE_H + PANEL_TITLE_H;
    let legend_top = panel_top + panel_h + AXIS_BOTTOM + 8.0;
    Layout {
        scale,
        lo,
        panel_h,
        panel_left: [
            OUTER + AXIS_LEFT,
            OUTER + AXIS_LEFT + PANEL_W + GAP + AXIS_LEFT,
        ],
        panel_top,
        legend_top,
        height: legend_top + legend_rows as f64 * LEGEND_ROW_H + OUTER,
    }
}

/// Formats a pixel coordinate. Inputs are finite by construction; the
/// fallback only guarantees valid SVG if that ever fails.
fn n(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.1}")
    } else {
        "0".to_string()
    }
}

fn escape(text: &str) -> String {
    let mut s = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => s.push_str("&amp;"),
            '<' => s.push_str("&lt;"),
            '>' => s.push_str("&gt;"),
            '"' => s.push_str("&quot;"),
            '\'' => s.push_str("&apos;"),
            // Control characters are not allowed in XML 1.0 at all.
            c if (c as u32) < 0x20 && !matches!(c, '\t' | '\n' | '\r') => s.push(' '),
            c => s.push(c),
        }
    }
    s
}

fn class_colour(c: SegmentClass) -> &'static str {
    match c {
        SegmentClass::Object => OBJECT_COLOUR,
        SegmentClass::Transfer => TRANSFER_COLOUR,
        SegmentClass::Blend => BLEND_COLOUR,
    }
}

/// Stroke attributes of a line style.
struct Stroke {
    width: f64,
    opacity: f64,
    dash: Option<&'static str>,
}

fn stroke(style: LineStyle) -> Stroke {
    match style {
        LineStyle::Demonstration => Stroke {
            width: 3.2,
            opacity: 1.0,
            dash: None,
        },
        LineStyle::Reproduction(i) => Stroke {
            width: 1.8,
            opacity: (0.9 - 0.15 * i as f64).max(0.35),
            dash: Some("7 4"),
        },
    }
}

fn stroke_attrs(s: &Stroke) -> String {
    let mut a = format!(
        "stroke-width=\"{}\" stroke-opacity=\"{:.2}\"",
        n(s.width),
        s.opacity
    );
    if let Some(d) = s.dash {
        let _ = write!(a, " stroke-dasharray=\"{d}\"");
    }
    a
}

/// Splits a series into single-class runs of pixel points. Each run ends on
/// the first point of the next run, so colours meet without a gap; unusable
/// points end a run without joining.
fn runs(series: &Series, view: View, l: &Layout) -> Vec<(SegmentClass, Vec<(f64, f64)>)> {
    let mut out: Vec<(SegmentClass, Vec<(f64, f64)>)> = Vec::new();
    let mut current: Option<(SegmentClass, Vec<(f64, f64)>)> = None;
    for (i, p) in series.points.iter().enumerate() {
        if !usable(p) {
            out.extend(current.take());
            continue;
        }
        let class = series
            .classes
            .get(i)
            .copied()
            .unwrap_or(SegmentClass::Transfer);
        let px = l.map(view, *p);
        match &mut current {
            Some((c, pts)) if *c == class => pts.push(px),
            Some((_, pts)) => {
                pts.push(px);
                out.extend(current.replace((class, vec![px])));
            }
            None => current = Some((class, vec![px])),
        }
    }
    out.extend(current);
    out.retain(|(_, pts)| pts.len() >= 2);
    out
}

fn polyline(pts: &[(f64, f64)]) -> String {
    let mut s = String::with_capacity(pts.len() * 14);
    for (i, (x, y)) in pts.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        s.push_str(&n(*x));
        s.push(',');
        s.push_str(&n(*y));
    }
    s
}

/// Tick positions (world) and the decimals that label them.
fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let first = (lo / step).ceil();
    let last = (hi / step).floor();
    // Bounded: the panel is at most a few hundred tick steps wide.
    let count = ((last - first).max(-1.0) + 1.0).min(1000.0) as usize;
    (0..count).map(|k| (first + k as f64) * step).collect()
}

fn nice_step(raw: f64) -> f64 {
    let e = raw.log10().floor();
    let base = 10f64.powf(e);
    let f = raw / base;
    let m = if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    m * base
}

fn tick_label(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).clamp(0.0, 9.0) as usize;
    let s = format!("{v:.decimals$}");
    // "-0.00" is just zero.
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// Renders the plot as a standalone SVG document.
pub fn render(plot: &Plot) -> String {
    let legend = legend_entries(plot);
    let placed = flow(&legend);
    let rows = placed.last().map_or(0, |(_, row)| row + 1);
    let l = layout(plot, rows);

    let mut s = String::new();
    let _ = writeln!(
        s,
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"DejaVu Sans, Helvetica, Arial, sans-serif\" font-size=\"12\">",
        w = n(WIDTH),
        h = n(l.height)
    );
    let _ = writeln!(
        s,
        "<rect x=\"0\" y=\"0\" width=\"{}\" height=\"{}\" fill=\"white\"/>",
        n(WIDTH),
        n(l.height)
    );
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" font-size=\"18\" font-weight=\"bold\">{}</text>",
        n(WIDTH / 2.0),
        n(TITLE_H - 12.0),
        escape(&plot.title)
    );
    for view in [View::Top, View::Side] {
        panel(&mut s, plot, &l, view);
    }
    draw_legend(&mut s, &legend, &placed, l.legend_top);
    s.push_str("</svg>\n");
    s
}

/// Writes [`render`] output atomically.
pub fn write_svg(path: &Path, plot: &Plot) -> io::Result<()> {
    write_atomic(path, render(plot).as_bytes())
}

fn panel(s: &mut String, plot: &Plot, l: &Layout, view: View) {
    let left = l.panel_left[view.index()];
    let top = l.panel_top;
    let (w, h) = (PANEL_W, l.panel_h);
    let v = view.vertical();
    let (name, vname) = match view {
        View::Top => ("top view (x–y)", "y [m]"),
        View::Side => ("side view (x–z)", "z [m]"),
    };
    let id = match view {
        View::Top => "clip-top",
        View::Side => "clip-side",
    };

    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" font-size=\"14\">{name}</text>",
        n(left + w / 2.0),
        n(top - 8.0)
    );
    let _ = writeln!(
        s,
        "<clipPath id=\"{id}\"><rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\"/></clipPath>",
        n(left),
        n(top),
        n(w),
        n(h)
    );

    // Grid and tick labels; one step for both axes (equal scale gives
    // square grid cells), fine enough for a few labels on the short axis.
    let step = nice_step((TICK_PX / l.scale).min(h / l.scale / 5.0));
    let mut grid = String::new();
    let mut labels = String::new();
    for x in ticks(l.lo[0], l.lo[0] + w / l.scale, step) {
        let (px, _) = l.map(view, [x, l.lo[1], l.lo[2]]);
        let _ = writeln!(
            grid,
            "<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\"/>",
            n(px),
            n(top),
            n(top + h)
        );
        let _ = writeln!(
            labels,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            n(px),
            n(top + h + 16.0),
            tick_label(x, step)
        );
    }
    for y in ticks(l.lo[v], l.lo[v] + h / l.scale, step) {
        let mut p = l.lo;
        p[v] = y;
        let (_, py) = l.map(view, p);
        let _ = writeln!(
            grid,
            "<line x1=\"{0}\" y1=\"{1}\" x2=\"{2}\" y2=\"{1}\"/>",
            n(left),
            n(py),
            n(left + w)
        );
        let _ = writeln!(
            labels,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>",
            n(left - 6.0),
            n(py + 4.0),
            tick_label(y, step)
        );
    }
    let _ = writeln!(
        s,
        "<g stroke=\"#e3e3e3\" stroke-width=\"1\">\n{grid}</g>\n<g fill=\"{NEUTRAL}\" font-size=\"11\">\n{labels}</g>"
    );
    let _ = writeln!(
        s,
        "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"{NEUTRAL}\" stroke-width=\"1\"/>",
        n(left),
        n(top),
        n(w),
        n(h)
    );
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" font-size=\"13\">x [m]</text>",
        n(left + w / 2.0),
        n(top + h + 36.0)
    );
    let (vx, vy) = (left - 50.0, top + h / 2.0);
    let _ = writeln!(
        s,
        "<text x=\"{0}\" y=\"{1}\" text-anchor=\"middle\" font-size=\"13\" transform=\"rotate(-90 {0} {1})\">{vname}</text>",
        n(vx),
        n(vy)
    );

    let _ = writeln!(s, "<g clip-path=\"url(#{id})\">");
    let frames: Vec<&FrameGlyph> = plot.frames.iter().filter(|f| usable(&f.origin)).collect();
    // Hulls under the lines, triads and labels above them (they are small
    // and would otherwise vanish under a thick demonstration).
    for f in &frames {
        hull(s, f, l, view);
    }
    // Demonstrations first, so the thin reproductions stay visible on top.
    let mut order: Vec<&Series> = plot.series.iter().collect();
    order.sort_by_key(|s| match s.style {
        LineStyle::Demonstration => 0,
        LineStyle::Reproduction(i) => i.saturating_add(1),
    });
    for series in order {
        draw_series(s, series, l, view);
    }
    let mut label_boxes = Vec::new();
    for f in &frames {
        triad(s, f, l, view, &mut label_boxes);
    }
    s.push_str("</g>\n");
}

fn draw_series(s: &mut String, series: &Series, l: &Layout, view: View) {
    let st = stroke(series.style);
    for (class, pts) in runs(series, view, l) {
        let pts = polyline(&pts);
        if class == SegmentClass::Blend {
            // The translucent band marks the blend region beyond the line.
            let _ = writeln!(
                s,
                "<polyline points=\"{pts}\" fill=\"none\" stroke=\"{BLEND_COLOUR}\" stroke-width=\"{}\" stroke-opacity=\"{:.2}\" stroke-linecap=\"round\" stroke-linejoin=\"round\"/>",
                n(st.width + 7.0),
                0.22 * st.opacity
            );
        }
        let _ = writeln!(
            s,
            "<polyline points=\"{pts}\" fill=\"none\" stroke=\"{}\" {} stroke-linejoin=\"round\"/>",
            class_colour(class),
            stroke_attrs(&st)
        );
    }
    // Start marker: shows direction and keeps a single point visible.
    if let Some(p) = series.points.iter().find(|p| usable(p)) {
        let (x, y) = l.map(view, *p);
        let _ = writeln!(
            s,
            "<circle cx=\"{}\" cy=\"{}\" r=\"4\" fill=\"white\" stroke=\"{NEUTRAL}\" stroke-width=\"1.5\" stroke-opacity=\"{:.2}\"/>",
            n(x),
            n(y),
            st.opacity
        );
    }
}

/// Label box (left, top, right, bottom) in pixels.
type LabelBox = (f64, f64, f64, f64);

/// Moves a label down until it no longer overlaps an earlier one, so close
/// frames (common in the side view) stay readable.
fn place_label(x: f64, y: f64, text: &str, placed: &mut Vec<LabelBox>) -> (f64, f64) {
    let w = text.chars().count() as f64 * CHAR_W * 0.92;
    let mut y = y;
    for _ in 0..8 {
        let b = (x, y - 10.0, x + w, y + 2.0);
        let clash = placed
            .iter()
            .any(|p| b.0 < p.2 && p.0 < b.2 && b.1 < p.3 && p.1 < b.3);
        if !clash {
            placed.push(b);
            break;
        }
        y += 13.0;
    }
    (x, y)
}

/// Dashed hull circle: a sphere projects to a circle of the same radius in
/// every orthographic view.
fn hull(s: &mut String, f: &FrameGlyph, l: &Layout, view: View) {
    if let Some(r) = usable_radius(f.radius) {
        let (ox, oy) = l.map(view, f.origin);
        let _ = writeln!(
            s,
            "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" fill=\"none\" stroke=\"#666666\" stroke-width=\"1.2\" stroke-dasharray=\"5 3\" stroke-opacity=\"{:.2}\"/>",
            n(ox),
            n(oy),
            n(r * l.scale),
            stroke(f.style).opacity
        );
    }
}

/// Axis triad, origin dot and label.
fn triad(s: &mut String, f: &FrameGlyph, l: &Layout, view: View, labels: &mut Vec<LabelBox>) {
    let (ox, oy) = l.map(view, f.origin);
    let opacity = stroke(f.style).opacity;
    let v = view.vertical();
    let _ = writeln!(s, "<g opacity=\"{opacity:.2}\">");
    let rot_ok = f.rotation.iter().flatten().all(|c| c.is_finite());
    if rot_ok {
        // z first, so x (usually the most telling axis) ends up on top.
        for axis in [2usize, 1, 0] {
            let col = [
                f.rotation[0][axis],
                f.rotation[1][axis],
                f.rotation[2][axis],
            ];
            let norm = col.iter().map(|c| c * c).sum::<f64>().sqrt();
            if norm == 0.0 {
                continue;
            }
            let (dx, dy) = (col[0] / norm * TRIAD_PX, -col[v] / norm * TRIAD_PX);
            let colour = AXIS_COLOURS[axis];
            let letter = ["x", "y", "z"][axis];
            if dx.hypot(dy) < 3.0 {
                // Axis along the line of sight: a ring, like the ⊙ symbol.
                let _ = writeln!(
                    s,
                    "<circle cx=\"{}\" cy=\"{}\" r=\"4.5\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.6\"/>",
                    n(ox),
                    n(oy)
                );
                continue;
            }
            let _ = writeln!(
                s,
                "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{colour}\" stroke-width=\"2.2\" stroke-linecap=\"round\"/>",
                n(ox),
                n(oy),
                n(ox + dx),
                n(oy + dy)
            );
            let _ = writeln!(
                s,
                "<text x=\"{}\" y=\"{}\" fill=\"{colour}\" font-size=\"9\" text-anchor=\"middle\">{letter}</text>",
                n(ox + dx * 1.3),
                n(oy + dy * 1.3 + 3.0)
            );
        }
    }
    let (lx, ly) = place_label(ox + 6.0, oy - 7.0, &f.label, labels);
    let _ = writeln!(
        s,
        "<circle cx=\"{}\" cy=\"{}\" r=\"2\" fill=\"{NEUTRAL}\"/>\n<text x=\"{}\" y=\"{}\" font-size=\"11\" fill=\"{NEUTRAL}\" stroke=\"white\" stroke-width=\"3\" paint-order=\"stroke\">{}</text>\n</g>",
        n(ox),
        n(oy),
        n(lx),
        n(ly),
        escape(&f.label)
    );
}

#[derive(Debug, Clone, PartialEq)]
enum LegendEntry {
    Class(SegmentClass),
    Series(String, LineStyle),
    Start,
    Triad,
    Hull,
}

impl LegendEntry {
    fn text(&self) -> &str {
        match self {
            LegendEntry::Class(SegmentClass::Object) => "object segment",
            LegendEntry::Class(SegmentClass::Transfer) => "transfer segment",
            LegendEntry::Class(SegmentClass::Blend) => "two frames / blend",
            LegendEntry::Series(label, _) => label,
            LegendEntry::Start => "start",
            LegendEntry::Triad => "frame axes x, y, z",
            LegendEntry::Hull => "hull radius",
        }
    }
}

const LEGEND_SAMPLE_W: f64 = 34.0;

fn legend_entries(plot: &Plot) -> Vec<LegendEntry> {
    let mut v: Vec<LegendEntry> = [
        SegmentClass::Object,
        SegmentClass::Transfer,
        SegmentClass::Blend,
    ]
    .into_iter()
    .map(LegendEntry::Class)
    .collect();
    v.extend(
        plot.series
            .iter()
            .map(|s| LegendEntry::Series(s.label.clone(), s.style)),
    );
    if !plot.series.is_empty() {
        v.push(LegendEntry::Start);
    }
    if !plot.frames.is_empty() {
        v.push(LegendEntry::Triad);
    }
    if plot
        .frames
        .iter()
        .any(|f| usable_radius(f.radius).is_some())
    {
        v.push(LegendEntry::Hull);
    }
    v
}

/// Places entries left to right, wrapping to new rows: (x, row).
fn flow(entries: &[LegendEntry]) -> Vec<(f64, usize)> {
    let mut x = OUTER;
    let mut row = 0;
    entries
        .iter()
        .map(|e| {
            let w = LEGEND_SAMPLE_W + 6.0 + e.text().chars().count() as f64 * CHAR_W + 22.0;
            if x + w > WIDTH - OUTER && x > OUTER {
                x = OUTER;
                row += 1;
            }
            let at = (x, row);
            x += w;
            at
        })
        .collect()
}

fn draw_legend(s: &mut String, entries: &[LegendEntry], placed: &[(f64, usize)], top: f64) {
    s.push_str("<g font-size=\"12\">\n");
    for (e, &(x, row)) in entries.iter().zip(placed) {
        let y = top + row as f64 * LEGEND_ROW_H + LEGEND_ROW_H / 2.0;
        let (x0, x1) = (x, x + LEGEND_SAMPLE_W);
        let line = |colour: &str, attrs: &str| {
            format!(
                "<line x1=\"{0}\" y1=\"{2}\" x2=\"{1}\" y2=\"{2}\" stroke=\"{colour}\" {attrs}/>\n",
                n(x0),
                n(x1),
                n(y)
            )
        };
        match e {
            LegendEntry::Class(c) => {
                if *c == SegmentClass::Blend {
                    s.push_str(&line(
                        BLEND_COLOUR,
                        "stroke-width=\"10\" stroke-opacity=\"0.22\" stroke-linecap=\"round\"",
                    ));
                }
                s.push_str(&line(class_colour(*c), "stroke-width=\"3.2\""));
            }
            LegendEntry::Series(_, style) => {
                s.push_str(&line(NEUTRAL, &stroke_attrs(&stroke(*style))));
            }
            LegendEntry::Start => {
                let _ = writeln!(
                    s,
                    "<circle cx=\"{}\" cy=\"{}\" r=\"4\" fill=\"white\" stroke=\"{NEUTRAL}\" stroke-width=\"1.5\"/>",
                    n((x0 + x1) / 2.0),
                    n(y)
                );
            }
            LegendEntry::Triad => {
                for (k, colour) in AXIS_COLOURS.iter().enumerate() {
                    let a = x0 + k as f64 * 12.0;
                    let _ = writeln!(
                        s,
                        "<line x1=\"{0}\" y1=\"{2}\" x2=\"{1}\" y2=\"{2}\" stroke=\"{colour}\" stroke-width=\"2.2\" stroke-linecap=\"round\"/>",
                        n(a),
                        n(a + 9.0),
                        n(y)
                    );
                }
            }
            LegendEntry::Hull => {
                let _ = writeln!(
                    s,
                    "<circle cx=\"{}\" cy=\"{}\" r=\"7\" fill=\"none\" stroke=\"#666666\" stroke-width=\"1.2\" stroke-dasharray=\"5 3\"/>",
                    n((x0 + x1) / 2.0),
                    n(y)
                );
            }
        }
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{}\" fill=\"{NEUTRAL}\">{}</text>",
            n(x1 + 6.0),
            n(y + 4.0),
            escape(e.text())
        );
    }
    s.push_str("</g>\n");
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses `doc` as XML (well-formed, or an error); returns the root tag name.
    fn check_xml(doc: &str) -> Result<String, String> {
        roxmltree::Document::parse(doc)
            .map(|d| d.root_element().tag_name().name().to_string())
            .map_err(|e| e.to_string())
    }

    fn assert_good(svg: &str) {
        assert_eq!(check_xml(svg), Ok("svg".to_string()));
        assert!(!svg.contains("NaN"), "NaN in SVG");
        assert!(!svg.contains("inf"), "inf in SVG");
    }

    fn series(points: Vec<[f64; 3]>, classes: Vec<SegmentClass>, style: LineStyle) -> Series {
        Series {
            label: "demo".into(),
            points,
            classes,
            style,
        }
    }

    fn identity() -> [[f64; 3]; 3] {
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    }

    #[test]
    fn known_point_maps_to_expected_pixels_with_equal_aspect() {
        use SegmentClass::*;
        let plot = Plot {
            title: "t".into(),
            series: vec![series(
                vec![[0.0, 0.0, 0.0], [1.0, 0.5, 0.25]],
                vec![Object, Transfer],
                LineStyle::Demonstration,
            )],
            frames: vec![],
        };
        let l = layout(&plot, 1);
        // By hand: inner width 604 - 72 = 532 px for 1 m in x, the limiting
        // axis (y: 0.5 m and z: 0.25 m fit the derived panel height).
        assert_eq!(PANEL_W, 604.0);
        assert!((l.scale - 532.0).abs() < 1e-9, "{}", l.scale);
        assert!((l.panel_h - (532.0 * 0.5 + 72.0)).abs() < 1e-9);
        // x = 0 is INNER_PAD from the left edge; y = 0 INNER_PAD above the
        // bottom edge of the top view (y spans the full inner height).
        let (px, py) = l.map(View::Top, [0.0, 0.0, 0.0]);
        assert!((px - (OUTER + AXIS_LEFT + INNER_PAD)).abs() < 1e-9, "{px}");
        assert!(
            (py - (l.panel_top + l.panel_h - INNER_PAD)).abs() < 1e-9,
            "{py}"
        );
        // Side view: same x pixels in the other panel, z centred vertically.
        let (sx, sy) = l.map(View::Side, [0.0, 0.0, 0.0]);
        assert!((sx - (l.panel_left[1] + INNER_PAD)).abs() < 1e-9);
        let z_mid = l.panel_top + l.panel_h / 2.0;
        assert!((sy - (z_mid + 0.125 * 532.0)).abs() < 1e-9, "{sy}");
        // Equal aspect: 0.1 m is the same number of pixels on every axis.
        let d = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
        let o = [0.2, 0.2, 0.2];
        let top_x = d(l.map(View::Top, o), l.map(View::Top, [0.3, 0.2, 0.2]));
        let top_y = d(l.map(View::Top, o), l.map(View::Top, [0.2, 0.3, 0.2]));
        let side_z = d(l.map(View::Side, o), l.map(View::Side, [0.2, 0.2, 0.3]));
        assert!((top_x - 53.2).abs() < 1e-9 && (top_y - 53.2).abs() < 1e-9);
        assert!((side_z - 53.2).abs() < 1e-9);

        let svg = render(&plot);
        assert_good(&svg);
        // The start marker and the first polyline vertex sit on the mapped
        // pixel: 84 + 36 = 120 px, and 64 + 338 - 36 = 366 px; the second
        // point (1, 0.5) is 84 + 36 + 532 = 652 px and 366 - 266 = 100 px.
        assert!((py - 366.0).abs() < 1e-9);
        assert!(svg.contains("<circle cx=\"120.0\" cy=\"366.0\""), "{svg}");
        assert!(svg.contains("points=\"120.0,366.0 652.0,100.0\""), "{svg}");
    }

    #[test]
    fn colour_changes_at_class_change_without_gap() {
        use SegmentClass::*;
        let s = series(
            vec![
                [0.0, 0.0, 0.0],
                [0.1, 0.0, 0.0],
                [0.2, 0.0, 0.0],
                [0.3, 0.0, 0.0],
                [0.4, 0.0, 0.0],
            ],
            vec![Object, Object, Blend, Transfer, Transfer],
            LineStyle::Demonstration,
        );
        let plot = Plot {
            title: String::new(),
            series: vec![s.clone()],
            frames: vec![],
        };
        let l = layout(&plot, 1);
        let r = runs(&s, View::Top, &l);
        let classes: Vec<SegmentClass> = r.iter().map(|(c, _)| *c).collect();
        assert_eq!(classes, vec![Object, Blend, Transfer]);
        assert_eq!(r[0].1.len(), 3); // points 0, 1 and the shared point 2
        assert_eq!(r[1].1.len(), 2); // 2 and the shared point 3
        assert_eq!(r[2].1.len(), 2); // 3, 4
        for w in r.windows(2) {
            assert_eq!(w[0].1.last(), w[1].1.first(), "gap between runs");
        }
        let svg = render(&plot);
        assert_good(&svg);
        // Three runs per panel, plus the blend band underlay in each.
        assert_eq!(svg.matches("<polyline points=").count(), 2 * (3 + 1));
        for c in [OBJECT_COLOUR, TRANSFER_COLOUR, BLEND_COLOUR] {
            assert!(
                svg.contains(&format!("fill=\"none\" stroke=\"{c}\"")),
                "{c}"
            );
        }
    }

    #[test]
    fn invalid_points_break_the_line_and_missing_classes_are_transfer() {
        let s = series(
            vec![
                [0.0, 0.0, 0.0],
                [0.1, 0.0, 0.0],
                [f64::NAN, 0.0, 0.0],
                [0.3, 0.0, 0.0],
                [0.4, 1e300, 0.0],
                [0.5, 0.0, 0.0],
                [0.6, 0.0, 0.0],
            ],
            vec![SegmentClass::Object],
            LineStyle::Reproduction(0),
        );
        let plot = Plot {
            title: String::new(),
            series: vec![s.clone()],
            frames: vec![],
        };
        let l = layout(&plot, 1);
        assert!(l.scale.is_finite() && l.scale > 100.0, "outlier ignored");
        let r = runs(&s, View::Side, &l);
        // [0,1] (object then transfer, shared point), then [5,6]; the lone
        // point 3 between two invalid ones draws no line.
        assert_eq!(r.len(), 2, "{r:?}");
        assert_eq!(r[0].0, SegmentClass::Object);
        assert_eq!(r[0].1.len(), 2);
        assert_eq!(r[1].0, SegmentClass::Transfer);
        assert_good(&render(&plot));
    }

    #[test]
    fn degenerate_inputs_have_no_nan() {
        let p = [0.3, -0.2, 0.1];
        let cases = vec![
            Plot {
                title: "empty".into(),
                series: vec![],
                frames: vec![],
            },
            Plot {
                title: "empty series".into(),
                series: vec![series(vec![], vec![], LineStyle::Demonstration)],
                frames: vec![],
            },
            Plot {
                title: "one point".into(),
                series: vec![series(
                    vec![p],
                    vec![SegmentClass::Object],
                    LineStyle::Demonstration,
                )],
                frames: vec![],
            },
            Plot {
                title: "all equal".into(),
                series: vec![series(
                    vec![p; 50],
                    vec![SegmentClass::Blend; 50],
                    LineStyle::Reproduction(7),
                )],
                frames: vec![FrameGlyph {
                    label: "f".into(),
                    origin: p,
                    rotation: identity(),
                    radius: Some(0.0),
                    style: LineStyle::Demonstration,
                }],
            },
            Plot {
                title: "all invalid".into(),
                series: vec![series(
                    vec![[f64::NAN; 3], [f64::INFINITY, 0.0, 0.0]],
                    vec![],
                    LineStyle::Demonstration,
                )],
                frames: vec![FrameGlyph {
                    label: "bad".into(),
                    origin: [0.0, f64::NAN, 0.0],
                    rotation: [[f64::NAN; 3]; 3],
                    radius: Some(f64::NAN),
                    style: LineStyle::Reproduction(usize::MAX),
                }],
            },
            Plot {
                title: "frame only, bad rotation".into(),
                series: vec![],
                frames: vec![FrameGlyph {
                    label: "r".into(),
                    origin: [1e5, -1e5, 3.0],
                    rotation: [[f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]],
                    radius: Some(f64::INFINITY),
                    style: LineStyle::Demonstration,
                }],
            },
        ];
        for plot in &cases {
            let svg = render(plot);
            assert_good(&svg);
            let l = layout(plot, 1);
            assert!(l.scale.is_finite() && l.scale > 0.0, "{}", plot.title);
            assert!(l.lo.iter().all(|v| v.is_finite()), "{}", plot.title);
        }
        // A single point is still visible as the start marker.
        assert!(render(&cases[2]).contains("<circle cx="));
    }

    #[test]
    fn labels_are_escaped() {
        let plot = Plot {
            title: "a < b & \"c\"".into(),
            series: vec![Series {
                label: "<script>".into(),
                ..series(vec![[0.0; 3], [1.0; 3]], vec![], LineStyle::Demonstration)
            }],
            frames: vec![FrameGlyph {
                label: "o'k\u{1}".into(),
                origin: [0.5; 3],
                rotation: identity(),
                radius: Some(0.1),
                style: LineStyle::Demonstration,
            }],
        };
        let svg = render(&plot);
        assert_good(&svg);
        assert!(svg.contains("a &lt; b &amp; &quot;c&quot;"));
        assert!(svg.contains("&lt;script&gt;"));
        assert!(svg.contains("o&apos;k "));
    }

    #[test]
    fn frames_draw_triads_hull_and_label() {
        let plot = Plot {
            title: String::new(),
            series: vec![],
            frames: vec![FrameGlyph {
                label: "cup".into(),
                origin: [0.0; 3],
                rotation: identity(),
                radius: Some(0.05),
                style: LineStyle::Demonstration,
            }],
        };
        let svg = render(&plot);
        assert_good(&svg);
        let l = layout(&plot, 1);
        // Hull: 0.05 m at the common scale, in both panels.
        let r = format!("r=\"{}\"", n(0.05 * l.scale));
        assert_eq!(svg.matches(&r).count(), 2, "{svg}");
        // Top view: x and y are lines, z points at the viewer (ring);
        // side view: x and z are lines, y is a ring.
        for c in AXIS_COLOURS {
            assert!(svg.contains(&format!("stroke=\"{c}\" stroke-width=\"2.2\"")));
        }
        assert_eq!(svg.matches("r=\"4.5\"").count(), 2);
        assert!(svg.contains(">cup</text>"));
        assert!(svg.contains("hull radius"));
        assert!(svg.contains("frame axes x, y, z"));
    }

    #[test]
    fn styles_and_legend() {
        let plot = Plot {
            title: "styles".into(),
            series: vec![
                Series {
                    label: "reproduction 2".into(),
                    ..series(vec![[0.0; 3], [1.0; 3]], vec![], LineStyle::Reproduction(2))
                },
                Series {
                    label: "demonstration".into(),
                    ..series(vec![[0.0; 3], [1.0; 3]], vec![], LineStyle::Demonstration)
                },
            ],
            frames: vec![],
        };
        let svg = render(&plot);
        assert_good(&svg);
        // Demonstration drawn first (underneath) although listed second.
        let demo = svg
            .find("stroke-width=\"3.2\" stroke-opacity=\"1.00\"")
            .unwrap();
        let repro = svg
            .find("stroke-width=\"1.8\" stroke-opacity=\"0.60\" stroke-dasharray=\"7 4\"")
            .unwrap();
        assert!(demo < repro);
        for t in [
            "object segment",
            "transfer segment",
            "two frames / blend",
            "reproduction 2",
            "demonstration",
            "start",
        ] {
            assert!(svg.contains(&format!(">{t}</text>")), "{t}");
        }
        assert!(!svg.contains("frame axes"));
    }

    #[test]
    fn legend_wraps_and_grows_the_picture() {
        let many = |k: usize| Plot {
            title: String::new(),
            series: (0..k)
                .map(|i| Series {
                    label: format!("a rather long reproduction label {i}"),
                    ..series(vec![[0.0; 3], [1.0; 3]], vec![], LineStyle::Reproduction(i))
                })
                .collect(),
            frames: vec![],
        };
        let rows = |p: &Plot| flow(&legend_entries(p)).last().map_or(0, |e| e.1 + 1);
        assert_eq!(rows(&many(1)), 1);
        assert!(rows(&many(12)) >= 3);
        for (x, _) in flow(&legend_entries(&many(12))) {
            assert!(x < WIDTH - OUTER);
        }
        assert!(layout(&many(12), rows(&many(12))).height > layout(&many(1), 1).height);
        assert_good(&render(&many(12)));
    }

    #[test]
    fn ticks_and_labels() {
        assert_eq!(nice_step(0.13), 0.2);
        assert_eq!(nice_step(0.04), 0.05);
        assert_eq!(nice_step(1.0), 1.0);
        assert_eq!(nice_step(7.0), 10.0);
        assert_eq!(tick_label(-0.0000001, 0.05), "0.00");
        assert_eq!(tick_label(0.15, 0.05), "0.15");
        assert_eq!(tick_label(-0.4, 0.2), "-0.4");
        assert_eq!(tick_label(3.0, 1.0), "3");
        let t = ticks(-0.07, 0.31, 0.1);
        assert_eq!(t.len(), 4);
        assert!((t[0] - 0.0).abs() < 1e-12 && (t[3] - 0.3).abs() < 1e-12);
        assert!(ticks(0.01, 0.02, 0.1).is_empty());
    }

    #[test]
    fn write_svg_writes_the_rendered_text() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("plot.svg");
        let plot = Plot {
            title: "w".into(),
            series: vec![],
            frames: vec![],
        };
        write_svg(&p, &plot).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), render(&plot));
    }
}
