//! The value view: the adaptive grid and the value functions of a
//! spline-family controller; on a plant of two states those of every grid
//! method, over the phase plane, `J_k` as a heat map one stage at a time.

use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span, Text};
use ratatui::widgets::canvas::{Canvas, Points};
use ratatui::widgets::{Chart, Dataset, GraphType, Paragraph, Widget, Wrap};

use super::chart::{axis_labels, chart_axis, padded, range, stage_labels};
use super::format::{fmt_num, fmt_opt};
use super::{block, index_of};
use crate::controller::grid_nd::StageNd;
use crate::controller::opt_nd::Frame;
use crate::controller::{ControllerKind, StageView};
use crate::tui::app::{App, ControllerRow};
use crate::tui::theme::THEME;

/// The value-function view of a spline-family controller at the current
/// step: the adaptive grid per stage (thesis Fig 4.6) and the spline `J_k`
/// over it (Fig 4.7). On a plant of two states, for any grid method, the
/// grids over the phase plane and the heat map of one stage's `J_k`.
pub struct ValueView<'a>(pub &'a App);

/// Points per sampled spline curve.
const CURVE_SAMPLES: usize = 80;

impl Widget for ValueView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let Some(row) = app.value_row() else {
            render_no_value(app, area, buf);
            return;
        };
        let i = index_of(app, row);
        let color = Style::new()
            .fg(THEME.controller(i))
            .add_modifier(Modifier::BOLD);
        let others = app
            .rows
            .iter()
            .filter(|r| r.enabled && r.has_value_function())
            .count();
        if let Some((frame, stages)) = app.value_stages_nd() {
            if frame.dims() == 2 {
                let view = PlaneView {
                    app,
                    row,
                    frame,
                    stages,
                    color,
                    others,
                };
                view.render(area, buf);
                return;
            }
            // One state off the thesis' form: the scalar charts, the grid
            // values as points (there is no one-dimensional spline to sample).
            let scalar = scalar_views(frame, stages);
            render_scalar(row, &scalar, false, color, others, area, buf);
            return;
        }
        let stages = row.stages.as_deref().unwrap_or(&[]);
        render_scalar(row, stages, true, color, others, area, buf);
    }
}

/// What the view says when no running controller has a value function.
fn render_no_value(app: &App, area: Rect, buf: &mut Buffer) {
    let plane = app.problem.states() == 2;
    let what = match app.offers(ControllerKind::Spline) {
        Ok(()) if plane => "This view shows the grid controllers (spline, spline-ut, \
             spline-ut-scaled, dp11, dp202) on a plant of two states: each stage's \
             adaptive grid over the phase plane and J_k as a heat map. Switch one on \
             with its number key (see the live view), and run (space) or single-step (.)."
            .to_string(),
        Ok(()) => "This view shows the spline-family controllers (spline, spline-ut, \
             spline-ut-scaled): switch one on with its number key (see the live \
             view), and run (space) or single-step (.)."
            .to_string(),
        Err(why) => format!(
            "This view shows the spline-family controllers (spline, spline-ut, \
             spline-ut-scaled; with two states also dp11 and dp202), which do not run \
             on plant {}: {why}. Switch with p to one of the thesis' form or to one \
             of two states (sine-pair, reactor, pendulum, sine-chain).",
            app.problem.plant
        ),
    };
    let text = Text::from(vec![
        Line::styled("No value function to show yet.", THEME.title),
        Line::from(""),
        Line::from(what),
    ]);
    Paragraph::new(text)
        .wrap(Wrap { trim: true })
        .alignment(Alignment::Center)
        .block(block(Line::styled(" Value function ", THEME.title)))
        .render(area, buf);
}

/// The scalar view: the info line, the grids and the value functions;
/// `curves`: the stages carry splines to sample.
fn render_scalar(
    row: &ControllerRow,
    stages: &[StageView],
    curves: bool,
    color: Style,
    others: usize,
    area: Rect,
    buf: &mut Buffer,
) {
    let (x, u) = row
        .last_decision()
        .map_or((f64::NAN, f64::NAN), |(x, u)| (x.first(), u.first()));
    let step = row.u.len().saturating_sub(1);
    let mut info = vec![
        Span::styled(format!(" {} ", row.kind.name()), color),
        Span::styled(
            format!(
                "at step {step}: x={} → u={}, J_0={} ",
                fmt_num(x, 4),
                fmt_num(u, 4),
                fmt_opt(row.value, 4)
            ),
            THEME.header,
        ),
    ];
    if others > 1 {
        info.push(Span::styled(" ←/→ ", THEME.key));
        info.push(Span::styled(" other controller", THEME.hint));
    }
    let [info_area, charts] =
        Layout::vertical([Constraint::Length(1), Constraint::Fill(1)]).areas(area);
    Line::from(info).render(info_area, buf);
    let [grid_area, value_area] =
        Layout::horizontal([Constraint::Percentage(40), Constraint::Percentage(60)]).areas(charts);
    render_grid_chart(stages, color, grid_area, buf);
    render_value_chart(stages, curves, value_area, buf);
}

/// One-state stages of a grid method as the scalar charts read them (no
/// spline: `curves` off).
fn scalar_views(frame: &Frame, stages: &[StageNd]) -> Vec<StageView> {
    let to_state = |y: f64| {
        let mut x = [0.0; 2];
        frame.to_state(&[y, 0.0], &mut x);
        x[0]
    };
    stages
        .iter()
        .map(|st| {
            let axis = |v: &[Vec<f64>]| -> Vec<f64> {
                v.first()
                    .map(|a| a.iter().map(|&y| to_state(y)).collect())
                    .unwrap_or_default()
            };
            let points = axis(&st.axes);
            let values = if st.values.len() == points.len() {
                st.values.clone()
            } else {
                Vec::new()
            };
            StageView {
                k: st.k,
                init: axis(&st.init),
                points,
                values,
                ..StageView::default()
            }
        })
        .collect()
}

fn is_init_point(init: &[f64], p: f64) -> bool {
    init.iter()
        .any(|&q| (q - p).abs() <= 1e-12 * q.abs().max(1.0))
}

fn render_grid_chart(stages: &[StageView], color: Style, area: Rect, buf: &mut Buffer) {
    let mut init_pts = Vec::new();
    let mut dummy_pts = Vec::new();
    for st in stages {
        let k = st.k as f64;
        for &p in st.init.iter().filter(|p| p.is_finite()) {
            init_pts.push((k, p));
        }
        for &p in st.points.iter().filter(|p| p.is_finite()) {
            if !is_init_point(&st.init, p) {
                dummy_pts.push((k, p));
            }
        }
    }
    let n = stages.len().saturating_sub(1);
    let (xlabels, xb) = stage_labels(n);
    let yb = padded(range(init_pts.iter().chain(dummy_pts.iter()).map(|p| &p.1)));
    let datasets = vec![
        Dataset::default()
            .name("G_k^init")
            .marker(Marker::Dot)
            .graph_type(GraphType::Scatter)
            .style(color)
            .data(&init_pts),
        Dataset::default()
            .name("dummies")
            .marker(Marker::Dot)
            .graph_type(GraphType::Scatter)
            .style(THEME.grid_dummy)
            .data(&dummy_pts),
    ];
    let legend = Line::from(vec![
        Span::styled(" • G_k^init ", color),
        Span::styled(" • dummies ", THEME.grid_dummy),
    ]);
    Chart::new(datasets)
        .block(
            block(Line::styled(" Adaptive grid G_k (Fig 4.6) ", THEME.title)).title_bottom(legend),
        )
        .x_axis(chart_axis("k", xb, xlabels))
        .y_axis(chart_axis("x", yb, axis_labels(yb)))
        .legend_position(None)
        .render(area, buf);
}

/// Points `(x, J)` per stage `k`.
type PerStage = Vec<(usize, Vec<(f64, f64)>)>;

/// The spline `J_k` of each stage that has one (with `splines`), sampled
/// over its grid, and the grid values of every stage (finite ones only).
fn value_curves(stages: &[StageView], splines: bool) -> (PerStage, PerStage) {
    let mut curves: PerStage = Vec::new();
    let mut points: PerStage = Vec::new();
    for st in stages {
        let pts: Vec<(f64, f64)> = st
            .points
            .iter()
            .zip(&st.values)
            .filter(|(x, v)| x.is_finite() && v.is_finite())
            .map(|(&x, &v)| (x, v))
            .collect();
        if splines && st.has_spline() {
            if let Some((lo, hi)) = range(st.points.iter()) {
                let curve = (0..CURVE_SAMPLES)
                    .map(|j| {
                        let x = lo + (hi - lo) * j as f64 / (CURVE_SAMPLES - 1) as f64;
                        (x, st.spline.eval(x))
                    })
                    .filter(|(_, v)| v.is_finite())
                    .collect();
                curves.push((st.k, curve));
            }
        }
        points.push((st.k, pts));
    }
    (curves, points)
}

/// The stage colours, as the value chart's bottom title.
fn stage_legend(stages: &[StageView]) -> Line<'static> {
    let mut legend = vec![Span::styled(" k:", THEME.header)];
    for st in stages {
        legend.push(Span::styled(
            format!(" {}", st.k),
            Style::new()
                .fg(THEME.stage(st.k))
                .add_modifier(Modifier::BOLD),
        ));
    }
    legend.push(Span::styled(" (J_0: the measured state) ", THEME.dim));
    Line::from(legend)
}

fn render_value_chart(stages: &[StageView], splines: bool, area: Rect, buf: &mut Buffer) {
    let (curves, points) = value_curves(stages, splines);
    let xb = padded(range(
        curves
            .iter()
            .chain(points.iter())
            .flat_map(|(_, p)| p.iter().map(|q| &q.0)),
    ));
    let yb = padded(range(
        curves
            .iter()
            .chain(points.iter())
            .flat_map(|(_, p)| p.iter().map(|q| &q.1)),
    ));
    let mut datasets: Vec<Dataset> = Vec::new();
    for (k, c) in &curves {
        datasets.push(
            Dataset::default()
                .name(format!("J_{k}"))
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::new().fg(THEME.stage(*k)))
                .data(c),
        );
    }
    for (k, p) in &points {
        let d = Dataset::default()
            .marker(Marker::Dot)
            .graph_type(GraphType::Scatter)
            .style(
                Style::new()
                    .fg(THEME.stage(*k))
                    .add_modifier(Modifier::BOLD),
            )
            .data(p);
        // J_0 is the value at the measured state only: a point, no curve.
        datasets.push(if *k == 0 { d.name("J_0") } else { d });
    }
    Chart::new(datasets)
        .block(
            block(Line::styled(
                " Value functions J_k on G_k^ext (Fig 4.7) ",
                THEME.title,
            ))
            .title_bottom(stage_legend(stages)),
        )
        .x_axis(chart_axis("x", xb, axis_labels(xb)))
        .y_axis(chart_axis("J", yb, axis_labels(yb)))
        .legend_position(None)
        .render(area, buf);
}

/// The heat map's ramp, low to high: a colour and a shade per level, so
/// that the levels also read in a terminal without colour.
const RAMP: [(Color, char); 8] = [
    (Color::Blue, '░'),
    (Color::LightBlue, '░'),
    (Color::Cyan, '▒'),
    (Color::Green, '▒'),
    (Color::LightGreen, '▓'),
    (Color::Yellow, '▓'),
    (Color::LightRed, '█'),
    (Color::Red, '█'),
];

/// `max / min` above which the heat map's ramp is logarithmic (positive
/// values only): a value function's few large values at the grid's edge
/// would otherwise leave most cells at the lowest level.
const LOG_RATIO: f64 = 100.0;

/// Grid coordinates `y` in state coordinates.
fn state_of(frame: &Frame, y: [f64; 2]) -> (f64, f64) {
    let mut x = [0.0; 2];
    frame.to_state(&y, &mut x);
    (x[0], x[1])
}

fn finite(p: &(f64, f64)) -> bool {
    p.0.is_finite() && p.1.is_finite()
}

/// One stage of a two-state grid method in state coordinates.
struct PlaneStage {
    k: usize,
    /// The points of `G_k^init`'s tensor grid.
    init: Vec<(f64, f64)>,
    /// The other grid points (`G_k^ext`'s buffer points, or dp202's lattice).
    dummies: Vec<(f64, f64)>,
    /// The predicted mean of `x_k`: the centre of `G_k^init`'s range on each
    /// axis (its ends lie symmetric about the mean, also after the target
    /// substitution); at k = 0 the measured state.
    mean: Option<(f64, f64)>,
}

impl PlaneStage {
    fn of(frame: &Frame, st: &StageNd) -> PlaneStage {
        let mut init = Vec::new();
        let mut dummies = Vec::new();
        if let [a0, a1, ..] = st.axes.as_slice() {
            let empty = Vec::new();
            let i0 = st.init.first().unwrap_or(&empty);
            let i1 = st.init.get(1).unwrap_or(&empty);
            for &p in a0 {
                for &q in a1 {
                    let x = state_of(frame, [p, q]);
                    if !finite(&x) {
                        continue;
                    }
                    if is_init_point(i0, p) && is_init_point(i1, q) {
                        init.push(x);
                    } else {
                        dummies.push(x);
                    }
                }
            }
        }
        let centre =
            |a: Option<&Vec<f64>>| range(a.into_iter().flatten()).map(|(lo, hi)| 0.5 * (lo + hi));
        let mean = match (centre(st.init.first()), centre(st.init.get(1))) {
            (Some(m0), Some(m1)) => Some(state_of(frame, [m0, m1])).filter(finite),
            _ => None,
        };
        PlaneStage {
            k: st.k,
            init,
            dummies,
            mean,
        }
    }

    fn points(&self) -> impl Iterator<Item = &(f64, f64)> {
        self.init.iter().chain(&self.dummies)
    }
}

/// The value view of a grid method on a plant of two states.
struct PlaneView<'a> {
    app: &'a App,
    row: &'a ControllerRow,
    frame: &'a Frame,
    stages: &'a [StageNd],
    color: Style,
    others: usize,
}

impl Widget for PlaneView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.app;
        let row = self.row;
        let k = app.shown_stage(self.stages.len());
        let last = self.stages.len().saturating_sub(1);
        let names = app.problem.plant.state_names();
        let name = |i: usize| -> String {
            names
                .get(i)
                .map_or_else(|| format!("x{}", i + 1), |s| s.to_string())
        };
        let names = [name(0), name(1)];
        let [info_area, charts] =
            Layout::vertical([Constraint::Length(1), Constraint::Fill(1)]).areas(area);
        let info = info_line(row, self.color, self.others > 1, info_area.width);
        info.render(info_area, buf);
        let [grid_area, heat_area] =
            Layout::horizontal([Constraint::Percentage(40), Constraint::Percentage(60)])
                .areas(charts);
        let plane: Vec<PlaneStage> = self
            .stages
            .iter()
            .map(|st| PlaneStage::of(self.frame, st))
            .collect();
        let measured = row
            .last_decision()
            .and_then(|(x, _)| match *x {
                [a, b, ..] => Some((a, b)).filter(finite),
                _ => None,
            })
            .or_else(|| plane.first().and_then(|s| s.mean));
        render_plane_grids(&plane, k, measured, self.color, &names, grid_area, buf);
        if let Some(st) = self.stages.get(k) {
            let heat = HeatMap {
                frame: self.frame,
                stage: st,
                last,
                mean: plane.get(k).and_then(|s| s.mean),
                measured,
                names: &names,
            };
            heat.render(heat_area, buf);
        }
    }
}

/// The line above a two-state controller's panels: its decision, and the
/// keys of the view, as much of each as `width` has room for (the keys'
/// words first go, then the step and a digit of each number).
fn info_line(row: &ControllerRow, color: Style, others: bool, width: u16) -> Line<'static> {
    let step = row.u.len().saturating_sub(1);
    let decision = |sig: usize, long: bool| {
        let entries = |v: &[f64]| match v {
            [x] => fmt_num(*x, sig),
            _ => {
                let e: Vec<String> = v.iter().map(|&x| fmt_num(x, sig)).collect();
                format!("({})", e.join(", "))
            }
        };
        let (x, u) = row.last_decision().map_or_else(
            || ("—".to_string(), "—".to_string()),
            |(x, u)| (entries(&x), entries(&u)),
        );
        let at = if long {
            format!("at step {step}: ")
        } else {
            String::new()
        };
        format!("{at}x={x} → u={u}, J_0={} ", fmt_opt(row.value, sig))
    };
    let keys = |words: bool| {
        let mut spans = Vec::new();
        if others {
            spans.push(Span::styled(" ←/→ ", THEME.key));
            if words {
                spans.push(Span::styled(" other controller ", THEME.hint));
            }
        }
        spans.push(Span::styled(" k/K ", THEME.key));
        if words {
            spans.push(Span::styled(" stage", THEME.hint));
        }
        spans
    };
    let tiers = [(4, true, true), (4, true, false), (3, false, false)];
    let mut line = Line::default();
    for (sig, long, words) in tiers {
        let mut spans = vec![
            Span::styled(format!(" {} ", row.kind.name()), color),
            Span::styled(decision(sig, long), THEME.header),
        ];
        spans.extend(keys(words));
        line = Line::from(spans);
        if line.width() <= usize::from(width) {
            break;
        }
    }
    line
}

/// The cell area of a plot inside a panel, and the value bounds it spans.
struct Plot {
    area: Rect,
    xb: [f64; 2],
    yb: [f64; 2],
}

impl Plot {
    /// Axes in `inner`: the second state's name and range at the left, the
    /// first's below, the rest for the plot; `None` when too small for one.
    fn frame(
        inner: Rect,
        xb: [f64; 2],
        yb: [f64; 2],
        names: &[String; 2],
        buf: &mut Buffer,
    ) -> Option<Plot> {
        let text = |l: &Line| l.to_string();
        let xl: Vec<String> = axis_labels(xb).iter().map(text).collect();
        let yl: Vec<String> = axis_labels(yb).iter().map(text).collect();
        let width = |s: &str| s.chars().count() as u16;
        let label_w = [&yl[0], &yl[2], &names[1]]
            .iter()
            .map(|s| width(s))
            .max()
            .unwrap_or(0);
        let cols = inner.width.checked_sub(label_w + 1)?;
        let rows = inner.height.checked_sub(2)?;
        if cols < 2 || rows < 1 {
            return None;
        }
        let area = Rect::new(inner.x + label_w + 1, inner.y, cols, rows);
        let axis_x = inner.x + label_w;
        for y in area.y..area.bottom() {
            buf.set_string(axis_x, y, "│", THEME.axis);
        }
        let base = area.bottom();
        buf.set_string(axis_x, base, "└", THEME.axis);
        buf.set_string(area.x, base, "─".repeat(cols as usize), THEME.axis);
        let right = |s: &str, y: u16, buf: &mut Buffer| {
            let w = width(s).min(label_w);
            buf.set_stringn(axis_x - w, y, s, w as usize, THEME.axis);
        };
        right(&yl[2], area.y, buf);
        if rows >= 2 {
            right(&yl[0], area.bottom() - 1, buf);
        }
        if rows >= 3 {
            right(&names[1], area.y + rows / 2, buf);
        }
        // Below: the range's ends, the name between them where it fits.
        let y = base + 1;
        let (lo, hi) = (&xl[0], &xl[2]);
        let (wl, wh, wn) = (width(lo), width(hi), width(&names[0]));
        buf.set_stringn(area.x, y, lo, cols as usize, THEME.axis);
        if wl + wh < cols {
            buf.set_string(area.right() - wh, y, hi, THEME.axis);
            if wl + wh + wn + 2 <= cols {
                let mid = area.x + wl + (cols - wl - wh - wn) / 2;
                buf.set_string(mid, y, &names[0], THEME.title);
            }
        }
        Some(Plot { area, xb, yb })
    }

    /// The cell holding `(x, y)`, if it lies within the bounds.
    fn cell(&self, (x, y): (f64, f64)) -> Option<(u16, u16)> {
        let fx = (x - self.xb[0]) / (self.xb[1] - self.xb[0]);
        let fy = (self.yb[1] - y) / (self.yb[1] - self.yb[0]);
        // NaN lies in no range.
        let unit = 0.0..=1.0;
        if !(unit.contains(&fx) && unit.contains(&fy)) {
            return None;
        }
        let (w, h) = (self.area.width, self.area.height);
        let c = ((fx * f64::from(w)) as u16).min(w - 1);
        let r = ((fy * f64::from(h)) as u16).min(h - 1);
        Some((self.area.x + c, self.area.y + r))
    }

    /// The state at the centre of cell `(c, r)` of the plot (0-based).
    fn centre(&self, c: u16, r: u16) -> (f64, f64) {
        let fx = (f64::from(c) + 0.5) / f64::from(self.area.width);
        let fy = (f64::from(r) + 0.5) / f64::from(self.area.height);
        (
            self.xb[0] + fx * (self.xb[1] - self.xb[0]),
            self.yb[1] - fy * (self.yb[1] - self.yb[0]),
        )
    }

    /// Writes `symbol` at `(x, y)` if it lies within the bounds.
    fn mark(&self, p: (f64, f64), symbol: &str, style: Style, buf: &mut Buffer) {
        if let Some((c, r)) = self.cell(p) {
            buf.set_string(c, r, symbol, style);
        }
    }
}

/// The marks of the measured state and a stage's predicted mean.
const MEASURED: &str = "●";
const MEAN: &str = "+";

/// The adaptive grid of every stage over the phase plane: the other stages
/// dim, stage `shown` bright (its `G_k^init` in the controller's colour and
/// the dummies grey), its predicted mean and the measured state marked.
fn render_plane_grids(
    plane: &[PlaneStage],
    shown: usize,
    measured: Option<(f64, f64)>,
    color: Style,
    names: &[String; 2],
    area: Rect,
    buf: &mut Buffer,
) {
    let legend = Line::from(vec![
        Span::styled(format!(" • G_{shown}^init"), color),
        Span::styled(" · dummies", THEME.grid_dummy),
        Span::styled(" ⣿ rest ", THEME.dim),
    ]);
    let panel =
        block(Line::styled(" Adaptive grids G_k (Fig 4.6) ", THEME.title)).title_bottom(legend);
    let inner = panel.inner(area);
    panel.render(area, buf);
    let points = || {
        plane
            .iter()
            .flat_map(PlaneStage::points)
            .chain(measured.iter())
    };
    let xb = padded(range(points().map(|p| &p.0)));
    let yb = padded(range(points().map(|p| &p.1)));
    let Some(plot) = Plot::frame(inner, xb, yb, names, buf) else {
        return;
    };
    let others: Vec<(f64, f64)> = plane
        .iter()
        .filter(|s| s.k != shown)
        .flat_map(|s| s.points().copied())
        .collect();
    Canvas::default()
        .marker(Marker::Braille)
        .x_bounds(xb)
        .y_bounds(yb)
        .paint(|ctx| {
            ctx.draw(&Points::new(&others, Color::DarkGray));
        })
        .render(plot.area, buf);
    if let Some(st) = plane.iter().find(|s| s.k == shown) {
        for &p in &st.dummies {
            plot.mark(p, "·", THEME.grid_dummy, buf);
        }
        for &p in &st.init {
            plot.mark(p, "•", color, buf);
        }
        if let Some(m) = st.mean.filter(|_| shown > 0) {
            plot.mark(m, MEAN, THEME.value, buf);
        }
    }
    if let Some(x) = measured {
        plot.mark(x, MEASURED, THEME.value, buf);
    }
}

/// `J_k` of one stage over the phase plane: per cell, the values at the
/// grid points around it interpolated bilinearly (in grid coordinates),
/// as a level of [`RAMP`]; blank outside the grid.
struct HeatMap<'a> {
    frame: &'a Frame,
    stage: &'a StageNd,
    /// The last stage, N.
    last: usize,
    mean: Option<(f64, f64)>,
    measured: Option<(f64, f64)>,
    names: &'a [String; 2],
}

/// The interval `[axis[i], axis[i + 1]]` holding `t` and the weight of its
/// right end; `None` outside the axis (ascending, two points or more).
fn bracket(axis: &[f64], t: f64) -> Option<(usize, f64)> {
    let (&first, &last) = (axis.first()?, axis.last()?);
    if axis.len() < 2 || !(first..=last).contains(&t) {
        return None;
    }
    let i = axis.partition_point(|&a| a <= t).clamp(1, axis.len() - 1) - 1;
    let h = axis[i + 1] - axis[i];
    let w = if h > 0.0 { (t - axis[i]) / h } else { 0.0 };
    Some((i, w.clamp(0.0, 1.0)))
}

/// The ramp's mapping of values to levels.
#[derive(Clone, Copy)]
struct Scale {
    lo: f64,
    hi: f64,
    log: bool,
}

impl Scale {
    fn of(values: &[f64]) -> Option<Scale> {
        let (lo, hi) = range(values)?;
        let log = lo > 0.0 && hi / lo > LOG_RATIO;
        Some(Scale { lo, hi, log })
    }

    fn level(&self, v: f64) -> Option<usize> {
        if !v.is_finite() {
            return None;
        }
        let f = if self.log {
            (v.max(self.lo).ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        };
        // Equal values: the middle of the ramp.
        let f = if f.is_finite() {
            f.clamp(0.0, 1.0)
        } else {
            0.5
        };
        Some(((f * RAMP.len() as f64) as usize).min(RAMP.len() - 1))
    }
}

impl HeatMap<'_> {
    /// The stage's axes and values when they agree in size (a call that
    /// failed part-way leaves a stage without its values).
    fn grid(&self) -> Option<(&[f64], &[f64], &[f64])> {
        let [a0, a1] = self.stage.axes.as_slice() else {
            return None;
        };
        let v = &self.stage.values;
        (!v.is_empty() && v.len() == a0.len() * a1.len()).then_some((a0, a1, v))
    }

    /// `J_k` at state `x`, interpolated; `None` outside the grid or where a
    /// value is not finite.
    fn value_at(&self, x: (f64, f64)) -> Option<f64> {
        let (a0, a1, v) = self.grid()?;
        let mut y = [0.0; 2];
        self.frame.to_grid(&[x.0, x.1], &mut y);
        let (i, s) = bracket(a0, y[0])?;
        let (j, t) = bracket(a1, y[1])?;
        let n1 = a1.len();
        let at = |i: usize, j: usize| v[i * n1 + j];
        let (v00, v01, v10, v11) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
        let r = (1.0 - s) * ((1.0 - t) * v00 + t * v01) + s * ((1.0 - t) * v10 + t * v11);
        r.is_finite().then_some(r)
    }
}

impl Widget for HeatMap<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let k = self.stage.k;
        let grid = self.grid();
        let scale = grid.and_then(|(_, _, v)| Scale::of(v));
        let mut legend = vec![Span::raw(" ")];
        let single = grid.is_some_and(|(a0, a1, _)| a0.len() < 2 || a1.len() < 2);
        if let Some(sc) = scale.filter(|_| !single) {
            legend.push(Span::styled(format!("{} ", fmt_num(sc.lo, 4)), THEME.value));
            for (c, ch) in RAMP {
                legend.push(Span::styled(ch.to_string(), Style::new().fg(c)));
            }
            legend.push(Span::styled(
                format!(" {} ", fmt_num(sc.hi, 4)),
                THEME.value,
            ));
            if sc.log {
                legend.push(Span::styled("log ", THEME.dim));
            }
        }
        legend.push(Span::styled(format!("· {MEAN} mean "), THEME.header));
        legend.push(Span::styled(format!("{MEASURED} x "), THEME.header));
        let title = format!(" J_{k} heat map · k = {k} of 0..{} (k/K) ", self.last);
        let panel = block(Line::styled(title, THEME.title)).title_bottom(Line::from(legend));
        let inner = panel.inner(area);
        panel.render(area, buf);
        let (Some((a0, a1, v)), Some(sc)) = (grid, scale) else {
            Paragraph::new("No values at this stage in the last call.")
                .style(THEME.dim)
                .wrap(Wrap { trim: true })
                .render(inner, buf);
            return;
        };
        if a0.len() < 2 || a1.len() < 2 {
            // Stage 0: the one value at the measured state.
            let at = self.measured.map_or_else(String::new, |(x, y)| {
                format!(
                    " at the measured state ({}, {})",
                    fmt_num(x, 4),
                    fmt_num(y, 4)
                )
            });
            let text = Text::from(vec![
                Line::from(""),
                Line::styled(format!("J_0 = {}{at}", fmt_num(v[0], 5)), THEME.value),
                Line::from(""),
                Line::styled("k/K: the stages with a grid", THEME.dim),
            ]);
            Paragraph::new(text)
                .alignment(Alignment::Center)
                .wrap(Wrap { trim: true })
                .render(inner, buf);
            return;
        }
        let corners: Vec<(f64, f64)> = [
            (a0[0], a1[0]),
            (a0[0], a1[a1.len() - 1]),
            (a0[a0.len() - 1], a1[0]),
            (a0[a0.len() - 1], a1[a1.len() - 1]),
        ]
        .into_iter()
        .map(|(p, q)| state_of(self.frame, [p, q]))
        .filter(finite)
        .collect();
        let xb = padded(range(corners.iter().map(|p| &p.0)));
        let yb = padded(range(corners.iter().map(|p| &p.1)));
        let Some(plot) = Plot::frame(inner, xb, yb, self.names, buf) else {
            return;
        };
        for r in 0..plot.area.height {
            for c in 0..plot.area.width {
                let level = self.value_at(plot.centre(c, r)).and_then(|v| sc.level(v));
                if let Some(l) = level {
                    let (color, ch) = RAMP[l];
                    buf[(plot.area.x + c, plot.area.y + r)]
                        .set_char(ch)
                        .set_style(Style::new().fg(color));
                }
            }
        }
        if let Some(m) = self.mean {
            plot.mark(m, MEAN, THEME.value, buf);
        }
        if let Some(x) = self.measured {
            plot.mark(x, MEASURED, THEME.value, buf);
        }
    }
}
