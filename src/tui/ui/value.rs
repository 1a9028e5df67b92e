//! The value view: the adaptive grid and the spline value functions of a
//! spline-family controller.

use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span, Text};
use ratatui::widgets::{Chart, Dataset, GraphType, Paragraph, Widget, Wrap};

use super::chart::{axis_labels, chart_axis, padded, range, stage_labels};
use super::format::{fmt_num, fmt_opt};
use super::{block, index_of};
use crate::controller::{ControllerKind, StageView};
use crate::tui::app::App;
use crate::tui::theme::THEME;

/// The value-function view of a spline-family controller at the current
/// step: the adaptive grid per stage (thesis Fig 4.6) and the spline `J_k`
/// over it (Fig 4.7).
pub struct ValueView<'a>(pub &'a App);

/// Points per sampled spline curve.
const CURVE_SAMPLES: usize = 80;

impl Widget for ValueView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let Some(row) = app.value_row() else {
            let what = match app.offers(ControllerKind::Spline) {
                Ok(()) => "This view shows the spline-family controllers (spline, spline-ut, \
                     spline-ut-scaled): switch one on with its number key (see the live \
                     view), and run (space) or single-step (.)."
                    .to_string(),
                Err(why) => format!(
                    "This view shows the spline-family controllers (spline, spline-ut, \
                     spline-ut-scaled), which do not run on plant {}: {why}. Switch to one \
                     of the thesis' form with p.",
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
            return;
        };
        let i = index_of(app, row);
        let color = Style::new()
            .fg(THEME.controller(i))
            .add_modifier(Modifier::BOLD);
        let stages = row.stages.as_deref().unwrap_or(&[]);
        let (x, u) = row
            .last_decision()
            .map_or((f64::NAN, f64::NAN), |(x, u)| (x.first(), u.first()));
        let step = row.u.len().saturating_sub(1);
        let others = app
            .rows
            .iter()
            .filter(|r| r.enabled && r.stages.is_some())
            .count();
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
            Layout::horizontal([Constraint::Percentage(40), Constraint::Percentage(60)])
                .areas(charts);
        render_grid_chart(stages, color, grid_area, buf);
        render_value_chart(stages, value_area, buf);
    }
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

/// The spline `J_k` of each stage that has one, sampled over its grid, and
/// the grid values of every stage (finite ones only).
fn value_curves(stages: &[StageView]) -> (PerStage, PerStage) {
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
        if st.has_spline() {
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

fn render_value_chart(stages: &[StageView], area: Rect, buf: &mut Buffer) {
    let (curves, points) = value_curves(stages);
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
