//! Dependency-free SVG plot of demonstrations, reproductions and frames.
//!
//! Two panels side by side: the top view (x right, y up) and the side view
//! (x right, z up), both at the same metre scale with equal aspect, so
//! distances can be compared by eye across panels and axes; below them the
//! linear and the angular speed against time. Each trajectory has one colour
//! (the demonstration black and thick, underneath; the reproductions thinner on
//! top, one Okabe-Ito colour each, colour-blind safe), the segment class is the
//! line style (object solid, transfer dashed, two frames / blend dotted).
//!
//! Points or frames with non-finite or absurd coordinates (beyond
//! ±[`MAX_COORD`] m) are skipped (a skipped point breaks its line), so the
//! output never contains `NaN`.

use std::fmt::Write as _;
use std::io;
use std::path::Path;

use teachonce_core::Speeds;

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
    /// Speeds between consecutive points against time, for the speed panels.
    pub speeds: Vec<Speeds>,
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

/// Demonstration (thick, black), the n-th reproduction (thinner, the n-th
/// palette colour; past the palette the colours repeat with other dashes) or the
/// reference trajectory of the n-th reproduction's scene (wide, translucent, in
/// that colour, underneath).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineStyle {
    /// The demonstration.
    Demonstration,
    /// The reproduction with this 0-based index.
    Reproduction(usize),
    /// A reference trajectory in the scene of the reproduction with this index
    /// (e.g. the human demonstration there), labelled with that scene's name.
    Reference(usize),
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
    /// The object's radius in metres, drawn as a solid circle.
    pub object_radius: Option<f64>,
    /// The hull radius `d_max` in metres, drawn as a dashed circle.
    pub d_max: Option<f64>,
    /// How the line is drawn.
    pub style: LineStyle,
}

/// Coordinates beyond this (metres) are treated as garbage and skipped; they
/// would squash everything else into a dot.
pub const MAX_COORD: f64 = 1e6;

/// The demonstration's colour: the black of the Okabe-Ito palette.
const DEMO_COLOUR: &str = "#000000";
/// The other seven Okabe-Ito colours (Okabe & Ito 2008, colour-blind safe), for
/// the reproductions; yellow last, it is the faintest on white.
const PALETTE: [&str; 7] = [
    "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442",
];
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
const SPEED_PANEL_H: f64 = 200.0;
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
    /// Top of the speed panels.
    speed_top: f64,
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
        let r = [f.object_radius, f.d_max]
            .into_iter()
            .filter_map(usable_radius)
            .fold(0.0, f64::max);
        include(f.origin, r);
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
    let speed_top = panel_top + panel_h + AXIS_BOTTOM + PANEL_TITLE_H + 8.0;
    let legend_top = speed_top + SPEED_PANEL_H + AXIS_BOTTOM + 8.0;
    Layout {
        scale,
        lo,
        panel_h,
        panel_left: [
            OUTER + AXIS_LEFT,
            OUTER + AXIS_LEFT + PANEL_W + GAP + AXIS_LEFT,
        ],
        panel_top,
        speed_top,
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

/// The colour of a line style.
fn colour(style: LineStyle) -> &'static str {
    match style {
        LineStyle::Demonstration => DEMO_COLOUR,
        LineStyle::Reproduction(i) | LineStyle::Reference(i) => PALETTE[i % PALETTE.len()],
    }
}

/// The stroke opacity of a style's lines, when not opaque.
fn opacity_attr(style: LineStyle) -> &'static str {
    match style {
        LineStyle::Reference(_) => " stroke-opacity=\"0.35\"",
        LineStyle::Demonstration | LineStyle::Reproduction(_) => "",
    }
}

/// The dash pattern of a segment class; reproductions past the palette (whose
/// colours repeat) use a second set of patterns.
fn dash(class: SegmentClass, style: LineStyle) -> Option<&'static str> {
    // A reference is a band under its reproduction: its classes are not known.
    if matches!(style, LineStyle::Reference(_)) {
        return None;
    }
    let second = matches!(style, LineStyle::Reproduction(i) if (i / PALETTE.len()) % 2 == 1);
    match (class, second) {
        (SegmentClass::Object, false) => None,
        (SegmentClass::Transfer, false) => Some("8 4"),
        (SegmentClass::Blend, false) => Some("2 3"),
        (SegmentClass::Object, true) => Some("14 3 2 3"),
        (SegmentClass::Transfer, true) => Some("6 3 2 3 2 3"),
        (SegmentClass::Blend, true) => Some("1 5"),
    }
}

fn width(style: LineStyle) -> f64 {
    match style {
        LineStyle::Demonstration => 3.2,
        LineStyle::Reproduction(_) => 1.8,
        LineStyle::Reference(_) => 6.0,
    }
}

/// Stroke attributes of a line of `class` in `style`.
fn stroke_attrs(class: SegmentClass, style: LineStyle) -> String {
    let mut a = format!(
        "stroke=\"{}\" stroke-width=\"{}\"{}",
        colour(style),
        n(width(style)),
        opacity_attr(style)
    );
    if let Some(d) = dash(class, style) {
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
    render_rows(
        plot,
        &[ViewRow {
            caption: String::new(),
            plot: plot.clone(),
        }],
    )
}

/// Renders the plot with one row of views per reproduction: the demonstration,
/// that reproduction, its reference and its frames, all rows at the same scale;
/// the speed panels and the legend below as in [`render`].
pub fn render_panels(plot: &Plot) -> String {
    let rows: Vec<ViewRow> = plot
        .series
        .iter()
        .filter_map(|s| match s.style {
            LineStyle::Reproduction(i) => Some((i, &s.label)),
            LineStyle::Demonstration | LineStyle::Reference(_) => None,
        })
        .map(|(i, label)| {
            let ours = |style: LineStyle| match style {
                LineStyle::Demonstration => true,
                LineStyle::Reproduction(j) | LineStyle::Reference(j) => i == j,
            };
            ViewRow {
                caption: format!("{label}: "),
                plot: Plot {
                    title: plot.title.clone(),
                    series: plot
                        .series
                        .iter()
                        .filter(|s| ours(s.style))
                        .cloned()
                        .collect(),
                    frames: plot
                        .frames
                        .iter()
                        .filter(|f| ours(f.style))
                        .cloned()
                        .collect(),
                },
            }
        })
        .collect();
    if rows.is_empty() {
        return render(plot);
    }
    render_rows(plot, &rows)
}

/// One row of a top and a side view.
struct ViewRow {
    /// Before each view's name.
    caption: String,
    /// What the row shows.
    plot: Plot,
}

/// Renders `rows` of top and side views, then the speed panels and the legend of
/// all of `plot`, at the one scale of all of `plot`.
fn render_rows(plot: &Plot, view_rows: &[ViewRow]) -> String {
    let legend = legend_entries(plot);
    let placed = flow(&legend);
    let rows = placed.last().map_or(0, |(_, row)| row + 1);
    let one_row = layout(plot, rows);
    let row_h = one_row.panel_h + AXIS_BOTTOM + PANEL_TITLE_H + 8.0;
    let more = view_rows.len().saturating_sub(1) as f64 * row_h;
    let l = Layout {
        speed_top: one_row.speed_top + more,
        legend_top: one_row.legend_top + more,
        height: one_row.height + more,
        ..one_row.clone()
    };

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
    for (r, row) in view_rows.iter().enumerate() {
        let at = Layout {
            panel_top: l.panel_top + r as f64 * row_h,
            ..l.clone()
        };
        for view in [View::Top, View::Side] {
            panel(&mut s, &row.plot, &at, view, &row.caption, r);
        }
    }
    for quantity in [Quantity::Linear, Quantity::Angular] {
        speed_panel(&mut s, plot, &l, quantity);
    }
    draw_legend(&mut s, &legend, &placed, l.legend_top);
    s.push_str("</svg>\n");
    s
}

/// Writes [`render`] output atomically.
pub fn write_svg(path: &Path, plot: &Plot) -> io::Result<()> {
    write_atomic(path, render(plot).as_bytes())
}

/// Writes [`render_panels`] output atomically.
pub fn write_svg_panels(path: &Path, plot: &Plot) -> io::Result<()> {
    write_atomic(path, render_panels(plot).as_bytes())
}

/// A panel's frame: title, clip path, grid, tick labels, border and axis names.
struct Axes {
    /// Left, top, width, height in pixels.
    area: (f64, f64, f64, f64),
    id: String,
    grid: String,
    labels: String,
}

impl Axes {
    /// Writes the title and the clip path `id`.
    fn open(s: &mut String, area: (f64, f64, f64, f64), name: &str, id: String) -> Self {
        let (left, top, w, h) = area;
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
        Axes {
            area,
            id,
            grid: String::new(),
            labels: String::new(),
        }
    }

    /// A vertical grid line at `px` and its label below the panel.
    fn x_tick(&mut self, px: f64, text: &str) {
        let (_, top, _, h) = self.area;
        let _ = writeln!(
            self.grid,
            "<line x1=\"{0}\" y1=\"{1}\" x2=\"{0}\" y2=\"{2}\"/>",
            n(px),
            n(top),
            n(top + h)
        );
        let _ = writeln!(
            self.labels,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{text}</text>",
            n(px),
            n(top + h + 16.0)
        );
    }

    /// A horizontal grid line at `py` and its label left of the panel.
    fn y_tick(&mut self, py: f64, text: &str) {
        let (left, _, w, _) = self.area;
        let _ = writeln!(
            self.grid,
            "<line x1=\"{0}\" y1=\"{1}\" x2=\"{2}\" y2=\"{1}\"/>",
            n(left),
            n(py),
            n(left + w)
        );
        let _ = writeln!(
            self.labels,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{text}</text>",
            n(left - 6.0),
            n(py + 4.0)
        );
    }

    /// Writes the grid, the labels, the border and the axis names, then opens
    /// the clipped group the data go in (the caller closes it).
    fn close(self, s: &mut String, xname: &str, vname: &str) {
        let (left, top, w, h) = self.area;
        let (grid, labels, id) = (self.grid, self.labels, self.id);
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
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" font-size=\"13\">{xname}</text>",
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
    }
}

/// A view of `plot`, its name after `caption`; `row` makes its clip path's id unique.
fn panel(s: &mut String, plot: &Plot, l: &Layout, view: View, caption: &str, row: usize) {
    let left = l.panel_left[view.index()];
    let top = l.panel_top;
    let (w, h) = (PANEL_W, l.panel_h);
    let v = view.vertical();
    let (name, vname) = match view {
        View::Top => ("top view (x–y)", "y [m]"),
        View::Side => ("side view (x–z)", "z [m]"),
    };
    let id = match view {
        View::Top => format!("clip-top-{row}"),
        View::Side => format!("clip-side-{row}"),
    };

    let mut axes = Axes::open(
        s,
        (left, top, w, h),
        &format!("{}{name}", escape(caption)),
        id,
    );

    // Grid and tick labels; one step for both axes (equal scale gives
    // square grid cells), fine enough for a few labels on the short axis.
    let step = nice_step((TICK_PX / l.scale).min(h / l.scale / 5.0));
    for x in ticks(l.lo[0], l.lo[0] + w / l.scale, step) {
        let (px, _) = l.map(view, [x, l.lo[1], l.lo[2]]);
        axes.x_tick(px, &tick_label(x, step));
    }
    for y in ticks(l.lo[v], l.lo[v] + h / l.scale, step) {
        let mut p = l.lo;
        p[v] = y;
        let (_, py) = l.map(view, p);
        axes.y_tick(py, &tick_label(y, step));
    }
    axes.close(s, "x [m]", vname);
    let frames: Vec<&FrameGlyph> = plot.frames.iter().filter(|f| usable(&f.origin)).collect();
    // Hulls under the lines, triads and labels above them (they are small
    // and would otherwise vanish under a thick demonstration).
    for f in &frames {
        hull(s, f, l, view);
    }
    for series in drawing_order(plot) {
        draw_series(s, series, l, view);
    }
    // Labels after all triads, so no triad covers a label.
    let mut label_boxes = Vec::new();
    let mut labels = String::new();
    for f in &frames {
        triad(s, f, l, view, &mut label_boxes, &mut labels);
    }
    s.push_str(&labels);
    s.push_str("</g>\n");
}

/// ` data-scene="NAME"` on a reproduction's lines and ` data-reference="NAME"` on
/// a reference's (NAME: the scene), so tools and tests find them.
fn scene_attr(series: &Series) -> String {
    match series.style {
        LineStyle::Demonstration => String::new(),
        LineStyle::Reproduction(_) => format!(" data-scene=\"{}\"", escape(&series.label)),
        LineStyle::Reference(_) => format!(" data-reference=\"{}\"", escape(&series.label)),
    }
}

/// What a speed panel shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    Linear,
    Angular,
}

impl Quantity {
    fn of(self, v: &Speeds) -> f64 {
        f64::from(match self {
            Quantity::Linear => v.linear,
            Quantity::Angular => v.angular,
        })
    }
}

fn usable_speed(v: &Speeds) -> bool {
    [v.t, v.linear, v.angular]
        .iter()
        .all(|x| x.is_finite() && f64::from(x.abs()) <= MAX_COORD)
}

/// The speed against time of every series: the left panel linear (m/s), the
/// right angular (rad/s), each scaled to its largest value.
fn speed_panel(s: &mut String, plot: &Plot, l: &Layout, quantity: Quantity) {
    let (left, top, w, h) = match quantity {
        Quantity::Linear => (l.panel_left[0], l.speed_top, PANEL_W, SPEED_PANEL_H),
        Quantity::Angular => (l.panel_left[1], l.speed_top, PANEL_W, SPEED_PANEL_H),
    };
    let (name, vname, id) = match quantity {
        Quantity::Linear => ("linear speed against time", "speed [m/s]", "clip-speed"),
        Quantity::Angular => (
            "angular speed against time",
            "angular speed [rad/s]",
            "clip-angular-speed",
        ),
    };
    let all = || {
        plot.series
            .iter()
            .flat_map(|s| s.speeds.iter().filter(|v| usable_speed(v)))
    };
    let t_lo = all().map(|v| f64::from(v.t)).fold(f64::INFINITY, f64::min);
    let t_hi = all()
        .map(|v| f64::from(v.t))
        .fold(f64::NEG_INFINITY, f64::max);
    let (t_lo, t_hi) = if t_lo < t_hi {
        (t_lo.min(0.0), t_hi)
    } else {
        (0.0, 1.0)
    };
    let y_hi = all().map(|v| quantity.of(v)).fold(0.0, f64::max);
    let y_hi = if y_hi > 0.0 { y_hi * 1.08 } else { 1.0 };
    let px = |t: f64| left + (t - t_lo) / (t_hi - t_lo) * w;
    let py = |y: f64| top + h - y / y_hi * h;

    let mut axes = Axes::open(s, (left, top, w, h), name, id.to_string());
    let t_step = nice_step((t_hi - t_lo) / 8.0);
    for t in ticks(t_lo, t_hi, t_step) {
        axes.x_tick(px(t), &tick_label(t, t_step));
    }
    let y_step = nice_step(y_hi / 4.0);
    for y in ticks(0.0, y_hi, y_step) {
        axes.y_tick(py(y), &tick_label(y, y_step));
    }
    axes.close(s, "t [s]", vname);
    for series in drawing_order(plot) {
        let pts: Vec<(f64, f64)> = series
            .speeds
            .iter()
            .filter(|v| usable_speed(v))
            .map(|v| (px(f64::from(v.t)), py(quantity.of(v))))
            .collect();
        if pts.len() >= 2 {
            let _ = writeln!(
                s,
                "<polyline{} points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{}\"{} stroke-linejoin=\"round\"/>",
                scene_attr(series),
                polyline(&pts),
                colour(series.style),
                n(speed_width(series.style)),
                opacity_attr(series.style)
            );
        }
    }
    s.push_str("</g>\n");
}

/// The width of a style's speed lines: thinner than in the views, a reference's
/// thin too (a real recording's speed is a dense sawtooth).
fn speed_width(style: LineStyle) -> f64 {
    match style {
        LineStyle::Reference(_) => 1.2,
        LineStyle::Demonstration | LineStyle::Reproduction(_) => width(style) * 0.7,
    }
}

/// Demonstrations first, then the references, so the thin reproductions stay
/// visible on top.
fn drawing_order(plot: &Plot) -> Vec<&Series> {
    let mut order: Vec<&Series> = plot.series.iter().collect();
    order.sort_by_key(|s| match s.style {
        LineStyle::Demonstration => (0, 0),
        LineStyle::Reference(i) => (1, i),
        LineStyle::Reproduction(i) => (2, i),
    });
    order
}

fn draw_series(s: &mut String, series: &Series, l: &Layout, view: View) {
    let scene = scene_attr(series);
    for (class, pts) in runs(series, view, l) {
        let pts = polyline(&pts);
        if class == SegmentClass::Blend {
            // A translucent band makes the dotted blend stretch easy to spot.
            let _ = writeln!(
                s,
                "<polyline points=\"{pts}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{}\" stroke-opacity=\"0.12\" stroke-linecap=\"round\" stroke-linejoin=\"round\"/>",
                colour(series.style),
                n(width(series.style) + 4.0),
            );
        }
        let _ = writeln!(
            s,
            "<polyline{scene} points=\"{pts}\" fill=\"none\" {} stroke-linejoin=\"round\"/>",
            stroke_attrs(class, series.style)
        );
    }
    // Start marker: shows direction and keeps a single point visible.
    if let Some(p) = series.points.iter().find(|p| usable(p)) {
        let (x, y) = l.map(view, *p);
        let _ = writeln!(
            s,
            "<circle cx=\"{}\" cy=\"{}\" r=\"4\" fill=\"white\" stroke=\"{}\" stroke-width=\"1.5\"/>",
            n(x),
            n(y),
            colour(series.style)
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

/// The object's radius (solid) and the hull radius `d_max` (dashed): a sphere
/// projects to a circle of the same radius in every orthographic view.
fn hull(s: &mut String, f: &FrameGlyph, l: &Layout, view: View) {
    let (ox, oy) = l.map(view, f.origin);
    for (r, dash) in [
        (f.object_radius, ""),
        (f.d_max, " stroke-dasharray=\"5 3\""),
    ] {
        if let Some(r) = usable_radius(r) {
            let _ = writeln!(
                s,
                "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" fill=\"none\" stroke=\"#666666\" stroke-width=\"1.2\"{dash} opacity=\"{:.2}\"/>",
                n(ox),
                n(oy),
                n(r * l.scale),
                frame_opacity(f.style)
            );
        }
    }
}

/// New frames of the reproductions are drawn lighter than the demonstration's.
fn frame_opacity(style: LineStyle) -> f64 {
    match style {
        LineStyle::Demonstration => 1.0,
        LineStyle::Reproduction(_) | LineStyle::Reference(_) => 0.75,
    }
}

/// A label on a white box, so it stays readable over lines (no `paint-order`
/// halo: converters render that as white blobs).
fn label(s: &mut String, x: f64, y: f64, text: &str) {
    let w = text.chars().count() as f64 * CHAR_W * 0.92;
    let _ = writeln!(
        s,
        "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"14\" fill=\"white\" fill-opacity=\"0.85\"/>\n<text x=\"{}\" y=\"{}\" font-size=\"11\" fill=\"{NEUTRAL}\">{}</text>",
        n(x - 2.0),
        n(y - 11.0),
        n(w + 4.0),
        n(x),
        n(y),
        escape(text)
    );
}

/// Axis triad and origin dot into `s`, the label into `labels`.
fn triad(
    s: &mut String,
    f: &FrameGlyph,
    l: &Layout,
    view: View,
    boxes: &mut Vec<LabelBox>,
    labels: &mut String,
) {
    let (ox, oy) = l.map(view, f.origin);
    let opacity = frame_opacity(f.style);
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
    let (lx, ly) = place_label(ox + 6.0, oy - 7.0, &f.label, boxes);
    let _ = writeln!(
        s,
        "<circle cx=\"{}\" cy=\"{}\" r=\"2\" fill=\"{NEUTRAL}\"/>",
        n(ox),
        n(oy)
    );
    s.push_str("</g>\n");
    let _ = writeln!(labels, "<g opacity=\"{opacity:.2}\">");
    label(labels, lx, ly, &f.label);
    labels.push_str("</g>\n");
}

#[derive(Debug, Clone, PartialEq)]
enum LegendEntry {
    Class(SegmentClass),
    Series(String, LineStyle),
    Start,
    Triad,
    ObjectRadius,
    DMax,
}

impl LegendEntry {
    fn text(&self) -> &str {
        match self {
            LegendEntry::Class(SegmentClass::Object) => "object segment (solid)",
            LegendEntry::Class(SegmentClass::Transfer) => "transfer segment (dashed)",
            LegendEntry::Class(SegmentClass::Blend) => "two frames / blend (dotted)",
            LegendEntry::Series(label, _) => label,
            LegendEntry::Start => "start",
            LegendEntry::Triad => "frame axes x, y, z",
            LegendEntry::ObjectRadius => "object radius",
            LegendEntry::DMax => "d_max (hull)",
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
    v.extend(plot.series.iter().map(|s| {
        let text = match s.style {
            LineStyle::Reference(_) => format!("{} (reference)", s.label),
            LineStyle::Demonstration | LineStyle::Reproduction(_) => s.label.clone(),
        };
        LegendEntry::Series(text, s.style)
    }));
    if !plot.series.is_empty() {
        v.push(LegendEntry::Start);
    }
    if !plot.frames.is_empty() {
        v.push(LegendEntry::Triad);
    }
    let any = |radius: fn(&FrameGlyph) -> Option<f64>| {
        plot.frames
            .iter()
            .any(|f| usable(&f.origin) && usable_radius(radius(f)).is_some())
    };
    if any(|f| f.object_radius) {
        v.push(LegendEntry::ObjectRadius);
    }
    if any(|f| f.d_max) {
        v.push(LegendEntry::DMax);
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
                let style = LineStyle::Reproduction(0);
                let mut attrs = format!("stroke-width=\"{}\"", n(width(style)));
                if let Some(d) = dash(*c, style) {
                    let _ = write!(attrs, " stroke-dasharray=\"{d}\"");
                }
                s.push_str(&line(NEUTRAL, &attrs));
            }
            LegendEntry::Series(_, style) => {
                let attrs = match style {
                    LineStyle::Reference(_) => format!(
                        "stroke-width=\"{}\"{}",
                        n(width(*style)),
                        opacity_attr(*style)
                    ),
                    LineStyle::Demonstration | LineStyle::Reproduction(_) => {
                        "stroke-width=\"3.2\"".to_string()
                    }
                };
                s.push_str(&line(colour(*style), &attrs));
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
            LegendEntry::ObjectRadius | LegendEntry::DMax => {
                let dash = if *e == LegendEntry::DMax {
                    " stroke-dasharray=\"5 3\""
                } else {
                    ""
                };
                let _ = writeln!(
                    s,
                    "<circle cx=\"{}\" cy=\"{}\" r=\"7\" fill=\"none\" stroke=\"#666666\" stroke-width=\"1.2\"{dash}/>",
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
            speeds: vec![],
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
        // Three runs per panel, plus the blend band underlay in each; one colour,
        // the class as the dash pattern.
        assert_eq!(svg.matches("<polyline points=").count(), 2 * (3 + 1));
        for class in [Object, Transfer, Blend] {
            let attrs = stroke_attrs(class, LineStyle::Demonstration);
            let line = format!("{attrs} stroke-linejoin");
            assert_eq!(svg.matches(&line).count(), 2, "{line}");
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
                    object_radius: Some(0.0),
                    d_max: Some(0.0),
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
                    object_radius: Some(f64::NAN),
                    d_max: Some(f64::NAN),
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
                    object_radius: None,
                    d_max: Some(f64::INFINITY),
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
                object_radius: Some(0.1),
                d_max: None,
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
                object_radius: Some(0.02),
                d_max: Some(0.05),
                style: LineStyle::Demonstration,
            }],
        };
        let svg = render(&plot);
        assert_good(&svg);
        let l = layout(&plot, 1);
        // Object radius (solid) and hull (dashed), at the common scale, in both panels.
        for (radius, dashed) in [(0.02, false), (0.05, true)] {
            let r = format!(
                "r=\"{}\" fill=\"none\" stroke=\"#666666\" stroke-width=\"1.2\"",
                n(radius * l.scale)
            );
            assert_eq!(svg.matches(&r).count(), 2, "{svg}");
            let with_dash = format!("{r} stroke-dasharray");
            assert_eq!(svg.matches(&with_dash).count(), if dashed { 2 } else { 0 });
        }
        // Top view: x and y are lines, z points at the viewer (ring);
        // side view: x and z are lines, y is a ring.
        for c in AXIS_COLOURS {
            assert!(svg.contains(&format!("stroke=\"{c}\" stroke-width=\"2.2\"")));
        }
        assert_eq!(svg.matches("r=\"4.5\"").count(), 2);
        assert!(svg.contains(">cup</text>"));
        assert!(svg.contains(">object radius</text>"));
        assert!(svg.contains(">d_max (hull)</text>"));
        assert!(!svg.contains("paint-order"));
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
        // Demonstration drawn first (underneath) although listed second; the
        // missing classes are transfers, dashed.
        let demo = svg
            .find("stroke=\"#000000\" stroke-width=\"3.2\" stroke-dasharray=\"8 4\"")
            .unwrap();
        let repro = svg.find("data-scene=\"reproduction 2\" points=").unwrap();
        assert!(demo < repro);
        assert!(svg.contains(&format!(
            "stroke=\"{}\" stroke-width=\"1.8\" stroke-dasharray=\"8 4\"",
            PALETTE[2]
        )));
        for t in [
            "object segment (solid)",
            "transfer segment (dashed)",
            "two frames / blend (dotted)",
            "reproduction 2",
            "demonstration",
            "start",
        ] {
            assert!(svg.contains(&format!(">{t}</text>")), "{t}");
        }
        assert!(!svg.contains("frame axes"));
    }

    #[test]
    fn one_colour_per_reproduction_then_other_dashes() {
        let n = PALETTE.len();
        let colours: std::collections::BTreeSet<&str> =
            (0..n).map(|i| colour(LineStyle::Reproduction(i))).collect();
        assert_eq!(colours.len(), n);
        assert!(!colours.contains(DEMO_COLOUR));
        for i in 0..n {
            let (a, b) = (LineStyle::Reproduction(i), LineStyle::Reproduction(i + n));
            assert_eq!(colour(a), colour(b));
            for class in [
                SegmentClass::Object,
                SegmentClass::Transfer,
                SegmentClass::Blend,
            ] {
                assert_ne!(dash(class, a), dash(class, b), "{i} {class:?}");
            }
        }
        // Within one style the three classes differ.
        let d = |c| dash(c, LineStyle::Demonstration);
        assert!(d(SegmentClass::Object).is_none());
        assert_ne!(d(SegmentClass::Transfer), d(SegmentClass::Blend));
    }

    #[test]
    fn speed_panels_draw_every_series_against_time() {
        let speeds = |k: f32| {
            (0..10)
                .map(|i| Speeds {
                    t: i as f32 * 0.1,
                    linear: k * i as f32,
                    angular: k * 0.5,
                })
                .collect::<Vec<_>>()
        };
        let plot = Plot {
            title: "speeds".into(),
            series: vec![
                Series {
                    speeds: speeds(0.1),
                    ..series(vec![[0.0; 3], [1.0; 3]], vec![], LineStyle::Demonstration)
                },
                Series {
                    label: "cube-moved".into(),
                    speeds: speeds(0.2),
                    ..series(vec![[0.0; 3], [1.0; 3]], vec![], LineStyle::Reproduction(0))
                },
            ],
            frames: vec![],
        };
        let svg = render(&plot);
        assert_good(&svg);
        for t in ["speed [m/s]", "angular speed [rad/s]", "t [s]"] {
            assert!(svg.contains(&format!(">{t}</text>")), "{t}");
        }
        // Two position panels and two speed panels for the reproduction.
        assert_eq!(svg.matches("data-scene=\"cube-moved\"").count(), 4);
        let doc = roxmltree::Document::parse(&svg).unwrap();
        let speed_lines: Vec<_> = doc
            .descendants()
            .filter(|e| e.has_tag_name("polyline"))
            .filter(|e| {
                e.attribute("stroke-width") == Some("2.2")
                    || e.attribute("stroke-width") == Some("1.3")
            })
            .collect();
        assert_eq!(speed_lines.len(), 4, "{svg}");
        // The largest speed (0.2 * 9 m/s) sits below the panel top, inside it.
        let l = layout(&plot, 1);
        for e in speed_lines {
            for p in e.attribute("points").unwrap().split(' ') {
                let y: f64 = p.split(',').nth(1).unwrap().parse().unwrap();
                assert!(
                    y > l.speed_top && y <= l.speed_top + SPEED_PANEL_H + 1e-9,
                    "{y}"
                );
            }
        }
    }

    #[test]
    fn panels_give_each_scene_a_row_with_its_reference_under_its_reproduction() {
        let line = |style, label: &str, y: f64| Series {
            label: label.into(),
            ..series(vec![[0.0, y, 0.0], [1.0, y, 0.5]], vec![], style)
        };
        let plot = Plot {
            title: "panels".into(),
            series: vec![
                line(LineStyle::Demonstration, "demonstration", 0.0),
                line(LineStyle::Reference(0), "moved", 0.1),
                line(LineStyle::Reproduction(0), "moved", 0.2),
                line(LineStyle::Reproduction(1), "turned", 0.3),
            ],
            frames: vec![],
        };
        let one = render(&plot);
        let panels = render_panels(&plot);
        assert_good(&panels);
        let doc = roxmltree::Document::parse(&panels).unwrap();
        let height = |svg: &str| {
            roxmltree::Document::parse(svg)
                .unwrap()
                .root_element()
                .attribute("height")
                .and_then(|h| h.parse::<f64>().ok())
                .unwrap()
        };
        // Two rows of views: one row taller than the single plot, the same scale.
        let l = layout(&plot, 1);
        let row_h = l.panel_h + AXIS_BOTTOM + PANEL_TITLE_H + 8.0;
        assert!((height(&panels) - height(&one) - row_h).abs() < 1e-6);
        for t in [
            "moved: top view (x–y)",
            "moved: side view (x–z)",
            "turned: top view (x–y)",
            "moved (reference)",
        ] {
            assert!(panels.contains(&format!(">{t}</text>")), "{t}");
        }
        let lines = |attr: &str, value: &str| {
            doc.descendants()
                .filter(|e| e.has_tag_name("polyline") && e.attribute(attr) == Some(value))
                .collect::<Vec<_>>()
        };
        // Each scene in its row's two views (no speeds here); the reference too,
        // translucent, in its scene's colour, drawn before it.
        assert_eq!(lines("data-scene", "moved").len(), 2);
        assert_eq!(lines("data-scene", "turned").len(), 2);
        let reference = lines("data-reference", "moved");
        assert_eq!(reference.len(), 2);
        for e in &reference {
            assert_eq!(e.attribute("stroke"), Some(PALETTE[0]));
            assert_eq!(e.attribute("stroke-opacity"), Some("0.35"));
        }
        let first = |attr: &str| panels.find(&format!("{attr}=\"moved\"")).unwrap();
        assert!(first("data-reference") < first("data-scene"));
        // Clip paths are unique: one per view and row, two for the speeds.
        let ids: std::collections::BTreeSet<&str> = doc
            .descendants()
            .filter(|e| e.has_tag_name("clipPath"))
            .filter_map(|e| e.attribute("id"))
            .collect();
        assert_eq!(ids.len(), 2 * 2 + 2, "{ids:?}");
        // The other scene's row has no reference and not the other reproduction.
        let rows_of_turned = panels.split("turned: top view").nth(1).unwrap();
        let row = rows_of_turned
            .split("linear speed against time")
            .next()
            .unwrap();
        assert!(!row.contains("data-reference") && !row.contains("data-scene=\"moved\""));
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
