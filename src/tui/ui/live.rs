//! The live view: this episode's trajectories, the Monte-Carlo costs and
//! execution times, and the x_k and u_k charts.

use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::Style;
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span, Text};
use ratatui::widgets::{
    Axis, Cell, Chart, Dataset, GraphType, LegendPosition, Paragraph, Row, Table, Widget, Wrap,
};

use super::chart::{axis_labels, chart_axis, padded, range, stage_labels};
use super::format::{fmt_num, fmt_opt, fmt_ratio, fmt_time, sparkline};
use super::{block, controller_style, NAME_WIDTH};
use crate::tui::app::{App, ControllerRow, Status};
use crate::tui::theme::THEME;

/// Width of the Monte-Carlo and timing table.
const STATS_WIDTH: u16 = 80;

/// The key that toggles controller `i`: 1..9, then 0, then o.
fn toggle_key(i: usize) -> String {
    match i {
        0..=8 => (i + 1).to_string(),
        9 => "0".to_string(),
        10 => "o".to_string(),
        _ => " ".to_string(),
    }
}

/// The rows (indices into [`App::rows`]) a table with room for `capacity`
/// rows shows, and how many switched-on rows lie above and below the window.
/// Only the controllers the problem offers ([`App::offered_rows`]; all of
/// them on the thesis' problems) have rows: every one when all fit; else the
/// switched-on ones (condensed), with the first switched-off ones filling
/// any room left (so a row just switched off stays in view); and when even
/// the switched-on ones do not fit, a window of them from [`App::row_scroll`].
pub fn shown_rows(app: &App, capacity: usize) -> (Vec<usize>, usize, usize) {
    let offered = app.offered_rows();
    if offered.len() <= capacity {
        return (offered, 0, 0);
    }
    let on: Vec<usize> = offered
        .iter()
        .copied()
        .filter(|&i| app.rows[i].enabled)
        .collect();
    if on.len() <= capacity {
        let room = capacity - on.len();
        let mut shown: Vec<usize> = offered
            .iter()
            .copied()
            .filter(|&i| !app.rows[i].enabled)
            .take(room)
            .chain(on)
            .collect();
        shown.sort_unstable();
        return (shown, 0, 0);
    }
    let capacity = capacity.max(1);
    let start = app.row_scroll.min(on.len() - capacity);
    let below = on.len() - capacity - start;
    (on[start..start + capacity].to_vec(), start, below)
}

/// The rows a table of height `height` (borders and column titles
/// included) has room for, at `row_height` lines a row.
pub fn table_capacity(height: u16, row_height: u16) -> usize {
    (height.saturating_sub(3) / row_height.max(1)) as usize
}

/// The title note of a table whose rows were condensed or scrolled.
fn window_note(app: &App, shown: usize, above: usize, below: usize) -> Option<String> {
    let offered = app.offered_rows();
    let off = offered.iter().filter(|&&i| !app.rows[i].enabled).count();
    if above + below > 0 {
        Some(format!(
            " {}-{} of {} on, PgUp/PgDn ",
            above + 1,
            above + shown,
            above + shown + below
        ))
    } else if shown < offered.len() && off > 0 {
        // Every row left out is an off one (the on rows always fit here).
        Some(format!(" {} off hidden ", offered.len() - shown))
    } else {
        None
    }
}

/// What a chart of the live view plots.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LiveChart {
    /// State `i` over the episode's steps.
    State(usize),
    /// Control `j` over the steps.
    Control(usize),
    /// The first two states against each other.
    Phase,
    /// The same in a strip too low for axes: the ranges go in its title.
    PhaseSmall,
}

/// Where the live view's parts go.
pub struct LiveLayout {
    pub trajectories: Rect,
    pub stats: Rect,
    /// Lines per row of the trajectory table: 1 (one state and one control a
    /// row), or on a plant of several states or controls, where that leaves
    /// room for the charts, one per state or control (all of them stacked).
    pub row_height: u16,
    /// The charts, when there is room: x_k and u_k on the thesis' problems;
    /// the phase plane first on a plant of several states.
    pub charts: Vec<(Rect, LiveChart)>,
}

/// Fixed columns of the trajectory table: key 1, name, x, u, cost (7 each),
/// 7 gaps and 2 borders; the rest goes to the three sparklines.
const TRAJECTORY_FIXED: u16 = 1 + NAME_WIDTH + 7 + 7 + 7 + 7 + 2;

/// The widest state or control name a stacked row labels its lines with.
const MAX_LABEL: usize = 8;

/// The smallest chart area worth drawing.
const MIN_CHART_HEIGHT: u16 = 8;

/// The smallest strip a phase plane without axes is drawn in (four lines of
/// braille within its borders).
const MIN_PHASE_STRIP: u16 = 6;

/// Width of the label columns of stacked rows: the longest state or
/// control name (at most [`MAX_LABEL`]).
fn label_width(app: &App) -> u16 {
    let plant = &app.problem.plant;
    plant
        .state_names()
        .into_iter()
        .chain(plant.control_names())
        .map(|s| s.chars().count())
        .max()
        .unwrap_or(1)
        .clamp(1, MAX_LABEL) as u16
}

/// The live view's layout for `app` in `body`: the two tables side by side
/// when both fit at full width. The tables get room for every row the
/// problem offers where the height allows, else for as many as fit
/// ([`shown_rows`] picks them); the charts only get what is left. On a plant
/// of several states or controls the trajectory rows stack them all where
/// that still leaves room for the charts, else show one of each.
pub fn live_layout(body: Rect, app: &App) -> LiveLayout {
    let n = app.offered_rows().len();
    if app.is_vector() {
        let (ns, nu) = (app.problem.states(), app.problem.controls());
        let height = ns.max(nu) as u16;
        let extra = 2 * (label_width(app) + 1);
        if let Some(l) = stacked_layout(body, app, n, height, extra) {
            return l;
        }
    }
    let sparks = 3 * (app.steps.min(200) as u16 + 1);
    let traj_w = TRAJECTORY_FIXED + sparks;
    let side = body.width >= traj_w + STATS_WIDTH;
    let room = if side { body.height } else { body.height / 2 };
    let rows = n.min(room.saturating_sub(3).max(1) as usize);
    let table_h = rows as u16 + 3;
    let (trajectories, stats, rest) = if side {
        let [top, rest] =
            Layout::vertical([Constraint::Length(table_h), Constraint::Fill(1)]).areas(body);
        let [t, s] =
            Layout::horizontal([Constraint::Length(traj_w), Constraint::Fill(1)]).areas(top);
        (t, s, rest)
    } else {
        let [t, s, rest] = Layout::vertical([
            Constraint::Length(table_h),
            Constraint::Length(table_h),
            Constraint::Fill(1),
        ])
        .areas(body);
        (t, s, rest)
    };
    LiveLayout {
        trajectories,
        stats,
        row_height: 1,
        charts: charts_layout(rest, app),
    }
}

/// The layout with every offered row `height` lines high, if all of them
/// fit and the charts keep their room.
fn stacked_layout(body: Rect, app: &App, n: usize, height: u16, extra: u16) -> Option<LiveLayout> {
    if height < 2 {
        return None;
    }
    let traj_h = n as u16 * height + 3;
    let stats_h = n as u16 + 3;
    let sparks = 3 * (app.steps.min(200) as u16 + 1);
    let traj_w = TRAJECTORY_FIXED + extra + sparks;
    let side = body.width >= traj_w + STATS_WIDTH;
    let used = if side { traj_h } else { traj_h + stats_h };
    if used + MIN_CHART_HEIGHT > body.height {
        return None;
    }
    let (trajectories, stats, rest) = if side {
        let [top, rest] =
            Layout::vertical([Constraint::Length(traj_h), Constraint::Fill(1)]).areas(body);
        let [t, s] =
            Layout::horizontal([Constraint::Length(traj_w), Constraint::Fill(1)]).areas(top);
        (
            t,
            Rect {
                height: stats_h,
                ..s
            },
            rest,
        )
    } else {
        let [t, s, rest] = Layout::vertical([
            Constraint::Length(traj_h),
            Constraint::Length(stats_h),
            Constraint::Fill(1),
        ])
        .areas(body);
        (t, s, rest)
    };
    Some(LiveLayout {
        trajectories,
        stats,
        row_height: height,
        charts: charts_layout(rest, app),
    })
}

/// The charts in `rest`: x_k and u_k on a plant of one state; with two
/// states or more the phase plane of the first two, then (with the width)
/// the state shown, then the control shown.
fn charts_layout(rest: Rect, app: &App) -> Vec<(Rect, LiveChart)> {
    if rest.height < MIN_CHART_HEIGHT {
        // What the tables leave on a plant of two states at 80x24 (five
        // controllers) still shows the phase plane's shape.
        if app.problem.states() >= 2 && rest.height >= MIN_PHASE_STRIP {
            return vec![(rest, LiveChart::PhaseSmall)];
        }
        return Vec::new();
    }
    let (si, ci) = shown_indices(app);
    let kinds: Vec<LiveChart> = if app.problem.states() < 2 {
        vec![LiveChart::State(si), LiveChart::Control(ci)]
    } else if rest.width >= 120 {
        vec![
            LiveChart::Phase,
            LiveChart::State(si),
            LiveChart::Control(ci),
        ]
    } else {
        vec![LiveChart::Phase, LiveChart::Control(ci)]
    };
    let n = kinds.len() as u32;
    let constraints: Vec<Constraint> = if n == 2 {
        vec![Constraint::Percentage(50), Constraint::Percentage(50)]
    } else {
        (0..n).map(|_| Constraint::Ratio(1, n)).collect()
    };
    let areas = Layout::horizontal(constraints).split(rest);
    areas.iter().copied().zip(kinds).collect()
}

/// The state and control the one-line rows and the charts show, within the
/// plant's dimensions.
fn shown_indices(app: &App) -> (usize, usize) {
    let n = app.problem.states().max(1);
    let m = app.problem.controls().max(1);
    (app.shown_state.min(n - 1), app.shown_control.min(m - 1))
}

/// The live view: this episode's trajectories, the Monte-Carlo costs and the
/// execution times, and (with room) the charts.
pub struct LiveView<'a>(pub &'a App);

impl Widget for LiveView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let l = live_layout(area, app);
        // Where the chart area has no room for it, the title points at the
        // phase plane's own view.
        let phase_elsewhere = app.problem.states() >= 2
            && !l
                .charts
                .iter()
                .any(|(_, c)| matches!(c, LiveChart::Phase | LiveChart::PhaseSmall));
        render_trajectories(app, l.trajectories, l.row_height, phase_elsewhere, buf);
        render_stats(app, l.stats, buf);
        for (a, chart) in l.charts {
            match chart {
                LiveChart::Phase => render_phase_chart(app, a, buf, false),
                LiveChart::PhaseSmall => render_phase_chart(app, a, buf, true),
                LiveChart::State(i) => render_series_chart(app, a, buf, Series::State(i)),
                LiveChart::Control(j) => render_series_chart(app, a, buf, Series::Control(j)),
            }
        }
    }
}

fn header_right(s: impl Into<String>) -> Cell<'static> {
    Cell::from(Line::from(s.into()).alignment(Alignment::Right))
}

/// A row's status where it has no trajectory to show; the cell spans the
/// rest of the row, so that a failure's message is not cut to a sparkline.
fn status_cell(row: &ControllerRow, span: u16) -> Option<Cell<'static>> {
    let cell = match row.status() {
        Status::Ready => return None,
        Status::Off => Cell::from(Span::styled("off", THEME.dim)),
        Status::Building => Cell::from(Span::styled("building…", THEME.message)),
        Status::Failed(m) => Cell::from(Span::styled(format!("failed: {m}"), THEME.error)),
    };
    Some(cell.column_span(span))
}

/// The shared scale of every state and every control over the running
/// controllers, and of the stage cost (from 0).
struct Scales {
    x: Vec<Option<(f64, f64)>>,
    u: Vec<Option<(f64, f64)>>,
    g: Option<(f64, f64)>,
}

impl Scales {
    fn of(app: &App) -> Scales {
        let running: Vec<&ControllerRow> = app
            .rows
            .iter()
            .filter(|r| r.status() == Status::Ready)
            .collect();
        let x = (0..app.problem.states())
            .map(|i| range(running.iter().flat_map(|r| r.x.iter().map(move |x| &x[i]))))
            .collect();
        let u = (0..app.problem.controls())
            .map(|j| {
                let data = range(running.iter().flat_map(|r| r.u.iter().map(move |u| &u[j])));
                // A bound near the controls is the scale's end: a full bar is
                // the upper bound, an empty one the lower.
                let (lo, hi) = near_bounds(app, j, data);
                data.map(|(dl, dh)| (lo.unwrap_or(dl), hi.unwrap_or(dh)))
            })
            .collect();
        let g = range(running.iter().flat_map(|r| r.g.iter())).map(|(_, hi)| (0.0, hi));
        Scales { x, u, g }
    }

    fn lo_hi(r: Option<(f64, f64)>) -> (String, String) {
        (
            fmt_num(r.map_or(f64::NAN, |r| r.0), 3),
            fmt_num(r.map_or(f64::NAN, |r| r.1), 3),
        )
    }
}

/// The finite bounds of control `j` near its values `data` (within the
/// values' span of them, or of their largest magnitude when they are flat):
/// the ones a chart or sparkline shows. A bound far from every value would
/// only squash the trajectory flat.
fn near_bounds(app: &App, j: usize, data: Option<(f64, f64)>) -> (Option<f64>, Option<f64>) {
    let b = &app.problem.bounds;
    let Some((dl, dh)) = data else {
        return (None, None);
    };
    let reach = (dh - dl).max(1e-3 * dl.abs().max(dh.abs())).max(1e-12);
    let near = |v: f64| v.is_finite() && v >= dl - reach && v <= dh + reach;
    let (lo, hi) = (b.lo()[j], b.hi()[j]);
    (near(lo).then_some(lo), near(hi).then_some(hi))
}

/// A controller's value of entry `i` at the last decision, NaN before one.
fn last_entry(r: &ControllerRow, state: bool, i: usize) -> f64 {
    r.last_decision()
        .and_then(|(x, u)| if state { x.get(i) } else { u.get(i) }.copied())
        .unwrap_or(f64::NAN)
}

/// Controller `i`'s row of the trajectory table: its status, or sparklines
/// of x, u and g on the shared `scales` (`sw` cells each) with the last
/// values and the cost so far. One line shows the state and control shown
/// ([`App::shown_state`], [`App::shown_control`]); a row of `height` > 1
/// lines stacks every state and every control, each with its name.
fn trajectory_row(app: &App, i: usize, scales: &Scales, sw: usize, height: u16) -> Row<'static> {
    let r = &app.rows[i];
    let key = Cell::from(Span::styled(toggle_key(i), THEME.hint));
    let name = Cell::from(Span::styled(r.kind.name(), controller_style(app, i)));
    let stacked = height > 1;
    let columns = if stacked { 8 } else { 6 };
    if let Some(c) = status_cell(r, columns) {
        return Row::new(vec![key, name, c]).height(height);
    }
    let color = Style::new().fg(THEME.controller(i));
    let spark = |v: &[f64], rg: Option<(f64, f64)>| {
        let (lo, hi) = rg.unwrap_or((0.0, 1.0));
        Line::styled(sparkline(v, lo, hi, sw), color)
    };
    let num = |v: f64, s: usize| Line::from(fmt_num(v, s)).alignment(Alignment::Right);
    let cost = if r.u.is_empty() { f64::NAN } else { r.cost };
    let g = Cell::from(spark(&r.g, scales.g));
    let cost = Cell::from(num(cost, 4));
    if !stacked {
        let (si, ci) = shown_indices(app);
        return Row::new(vec![
            key,
            name,
            Cell::from(spark(&r.state_series(si), scales.x[si])),
            Cell::from(num(last_entry(r, true, si), 3)),
            Cell::from(spark(&r.control_series(ci), scales.u[ci])),
            Cell::from(num(last_entry(r, false, ci), 3)),
            g,
            cost,
        ]);
    }
    let plant = &app.problem.plant;
    let labels = |names: Vec<&str>| -> Cell<'static> {
        Cell::from(Text::from(
            names
                .into_iter()
                .map(|n| Line::styled(n.to_string(), THEME.dim))
                .collect::<Vec<_>>(),
        ))
    };
    let xs = 0..app.problem.states();
    let us = 0..app.problem.controls();
    Row::new(vec![
        key,
        name,
        labels(plant.state_names()),
        Cell::from(Text::from(
            xs.clone()
                .map(|s| spark(&r.state_series(s), scales.x[s]))
                .collect::<Vec<_>>(),
        )),
        Cell::from(Text::from(
            xs.map(|s| num(last_entry(r, true, s), 3))
                .collect::<Vec<_>>(),
        )),
        labels(plant.control_names()),
        Cell::from(Text::from(
            us.clone()
                .map(|c| spark(&r.control_series(c), scales.u[c]))
                .collect::<Vec<_>>(),
        )),
        Cell::from(Text::from(
            us.map(|c| num(last_entry(r, false, c), 3))
                .collect::<Vec<_>>(),
        )),
        g,
        cost,
    ])
    .height(height)
}

/// The trajectory table's bottom line: the shared scales, and on a plant of
/// several states or controls which keys change the one shown.
fn scales_note(app: &App, scales: &Scales, stacked: bool) -> String {
    let plant = &app.problem.plant;
    let (xn, un) = (plant.state_names(), plant.control_names());
    let (si, ci) = shown_indices(app);
    let range = |name: &str, r| {
        let (lo, hi) = Scales::lo_hi(r);
        format!("{name} {lo} … {hi}")
    };
    let shown_bound = |j: usize| {
        let (lo, hi) = near_bounds(app, j, scales.u[j]);
        lo.is_some() || hi.is_some()
    };
    let boxed = if shown_bound(0) { " (the bounds)" } else { "" };
    if !app.is_vector() {
        return format!(
            " scales shared: {} · {}{boxed} ",
            range(xn[0], scales.x[0]),
            range(un[0], scales.u[0])
        );
    }
    let mut keys = Vec::new();
    if xn.len() > 1 {
        keys.push(if stacked {
            "i: the chart's state"
        } else {
            "i: next state"
        });
    }
    if un.len() > 1 {
        keys.push(if stacked {
            "u: the chart's control"
        } else {
            "u: next control"
        });
    }
    let ranges: Vec<String> = if stacked {
        xn.iter()
            .zip(&scales.x)
            .chain(un.iter().zip(&scales.u))
            .map(|(n, r)| range(n, *r))
            .collect()
    } else {
        vec![range(xn[si], scales.x[si]), range(un[ci], scales.u[ci])]
    };
    format!(
        " {} · scales shared: {} ",
        keys.join(" · "),
        ranges.join(" · ")
    )
}

fn render_trajectories(
    app: &App,
    area: Rect,
    height: u16,
    phase_elsewhere: bool,
    buf: &mut Buffer,
) {
    let scales = Scales::of(app);
    let stacked = height > 1;
    let extra = if stacked {
        2 * (label_width(app) + 1)
    } else {
        0
    };
    let spark = (area.width.saturating_sub(TRAJECTORY_FIXED + extra) / 3)
        .clamp(3, app.steps.min(200) as u16 + 1);
    let sw = spark as usize;
    let plant = &app.problem.plant;
    let (si, ci) = shown_indices(app);
    let (xn, un) = if stacked {
        ("x".to_string(), "u".to_string())
    } else {
        (
            plant.state_names()[si].to_string(),
            plant.control_names()[ci].to_string(),
        )
    };
    let mut titles = vec![Cell::from(""), Cell::from("controller")];
    if stacked {
        titles.push(Cell::from(""));
    }
    titles.push(Cell::from(format!("{xn}_k")));
    titles.push(header_right(xn.clone()));
    if stacked {
        titles.push(Cell::from(""));
    }
    titles.push(Cell::from(format!("{un}_k")));
    titles.push(header_right(un.clone()));
    titles.push(Cell::from("g_k"));
    titles.push(header_right("cost"));
    let header = Row::new(titles).style(THEME.column);
    let (shown, above, below) = shown_rows(app, table_capacity(area.height, height));
    let note = window_note(app, shown.len(), above, below);
    let rows = shown
        .iter()
        .map(|&i| trajectory_row(app, i, &scales, sw, height));
    let mut title = vec![
        Span::styled(" This episode ", THEME.title),
        Span::styled(
            format!("({} of {} steps, same noise for all) ", app.k, app.steps),
            THEME.header,
        ),
    ];
    if let Some(n) = note {
        title.push(Span::styled(n, THEME.message));
    }
    if phase_elsewhere {
        title.push(Span::styled(" Tab: phase plane ", THEME.hint));
    }
    let title = Line::from(title);
    let bottom = Line::styled(scales_note(app, &scales, stacked), THEME.dim);
    let label = Constraint::Length(label_width(app));
    let mut widths = vec![Constraint::Length(1), Constraint::Length(NAME_WIDTH)];
    if stacked {
        widths.push(label);
    }
    widths.extend([Constraint::Length(spark), Constraint::Length(7)]);
    if stacked {
        widths.push(label);
    }
    widths.extend([
        Constraint::Length(spark),
        Constraint::Length(7),
        Constraint::Length(spark),
        Constraint::Length(7),
    ]);
    Table::new(rows, widths)
        .header(header)
        .column_spacing(1)
        .block(block(title).title_bottom(bottom))
        .render(area, buf);
}

/// Controller `i`'s row of the statistics table, against `init`'s median
/// step time and the `best` mean cost.
fn stats_row(app: &App, i: usize, init: Option<f64>, best: Option<f64>) -> Row<'static> {
    let r = &app.rows[i];
    let right = |s: String| Cell::from(Line::from(s).alignment(Alignment::Right));
    let name = Cell::from(Span::styled(r.kind.name(), controller_style(app, i)));
    let thesis = right(
        r.kind
            .thesis_relative_time()
            .map_or_else(|| "—".to_string(), |t| format!("{t:.2}")),
    );
    if !r.enabled {
        // Empty cells of their own (a default `Cell` spans no column), so
        // that the thesis' time stays under "thesis".
        let mut cells = vec![name, Cell::from(Span::styled("off", THEME.dim))];
        cells.extend((0..5).map(|_| Cell::from("")));
        cells.push(thesis);
        return Row::new(cells);
    }
    let mean = r.mc.mean();
    let gap = match (app.gap_percent(r), mean, best) {
        (_, Some(m), Some(b)) if m == b => {
            Cell::from(Line::styled("best", THEME.best).alignment(Alignment::Right))
        }
        (Some(g), _, _) => right(format!("{:+.1}%", g)),
        _ => right("—".to_string()),
    };
    let median = r.median_seconds();
    let ratio = match (median, init) {
        (Some(m), Some(i)) if i > 0.0 => fmt_ratio(m / i),
        _ => "—".to_string(),
    };
    Row::new(vec![
        name,
        right(r.mc.n.to_string()),
        right(fmt_opt(mean, 4)),
        right(
            r.mc.standard_error()
                .map_or_else(|| "—".to_string(), |s| format!("±{}", fmt_num(s, 2))),
        ),
        gap,
        right(fmt_time(median)),
        right(ratio),
        thesis,
        match last_column(app) {
            LastColumn::Violations => right(
                r.violation_share(0)
                    .map_or_else(|| "—".to_string(), |f| format!("{:.1}%", 100.0 * f)),
            ),
            LastColumn::Bound => right(
                r.bound_share()
                    .map_or_else(|| "—".to_string(), |f| format!("{:.0}%", 100.0 * f)),
            ),
            LastColumn::Build => right(fmt_time(r.built)),
        },
    ])
}

/// What the statistics table's last column shows: the first state
/// constraint's violations, else the share of steps on a bound, else the
/// build time.
#[derive(Clone, Copy, PartialEq, Eq)]
enum LastColumn {
    Violations,
    Bound,
    Build,
}

fn last_column(app: &App) -> LastColumn {
    if !app.problem.constraints.is_empty() {
        LastColumn::Violations
    } else if app.problem.is_bounded() {
        LastColumn::Bound
    } else {
        LastColumn::Build
    }
}

fn render_stats(app: &App, area: Rect, buf: &mut Buffer) {
    let init = app.init_median();
    let best = app.best_mean();
    let header = Row::new(
        std::iter::once(Cell::from("controller")).chain(
            [
                "n",
                "mean",
                "±se",
                "gap",
                "step",
                "×init",
                "thesis",
                match last_column(app) {
                    LastColumn::Violations => "viol",
                    LastColumn::Bound => "bound",
                    LastColumn::Build => "build",
                },
            ]
            .into_iter()
            .map(header_right),
        ),
    )
    .style(THEME.column);
    let (shown, above, below) = shown_rows(app, table_capacity(area.height, 1));
    let rows = shown.iter().map(|&i| stats_row(app, i, init, best));
    let mut title = vec![
        Span::styled(" Monte-Carlo cost ", THEME.title),
        Span::styled(format!("({} episodes) · ", app.episodes_done), THEME.header),
        Span::styled("time per step ", THEME.title),
        Span::styled("vs init (Table 4.3) ", THEME.header),
    ];
    if above + below > 0 {
        title.push(Span::styled(format!("↑{above} ↓{below} "), THEME.message));
    }
    let title = Line::from(title);
    let not_here = app.rows.len() - app.offered_rows().len();
    let note = if init.is_none() {
        " switch init on for the ×init column ".to_string()
    } else if not_here > 0 {
        format!(
            " {not_here} controllers do not run on plant {} (their keys say why) ",
            app.problem.plant
        )
    } else if last_column(app) == LastColumn::Violations {
        let c = app
            .problem
            .constraints
            .iter()
            .next()
            .map_or(String::new(), |c| format!("{} <= 0", c.source()));
        format!(" viol: steps whose state breaks {c} ")
    } else if app.problem.is_bounded() {
        " bound: steps with a control on its bound · b: bounds off ".to_string()
    } else {
        " step: median decide() time · thesis: MATLAB 7.1, sine, its init literal ".to_string()
    };
    Table::new(
        rows,
        [
            Constraint::Length(NAME_WIDTH),
            Constraint::Length(5),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(6),
            Constraint::Length(6),
            Constraint::Length(7),
        ],
    )
    .header(header)
    .column_spacing(1)
    .block(block(title).title_bottom(Line::styled(note, THEME.dim)))
    .render(area, buf);
}

/// The phase-plane view: the first two states against each other, large,
/// beside the state and the control shown over the steps (`i`, `u`).
pub struct PhaseView<'a>(pub &'a App);

impl Widget for PhaseView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        if app.problem.states() < 2 {
            // Tab does not come here on such a plant; a stale view says why.
            let text = format!(
                "The phase plane needs two states; plant {} has one.",
                app.problem.plant
            );
            Paragraph::new(text)
                .wrap(Wrap { trim: true })
                .alignment(Alignment::Center)
                .block(block(Line::styled(" Phase plane ", THEME.title)))
                .render(area, buf);
            return;
        }
        let [phase, series] =
            Layout::horizontal([Constraint::Percentage(55), Constraint::Percentage(45)])
                .areas(area);
        let [xa, ua] = Layout::vertical([Constraint::Percentage(50), Constraint::Percentage(50)])
            .areas(series);
        let (si, ci) = shown_indices(app);
        render_phase_chart(app, phase, buf, false);
        render_series_chart(app, xa, buf, Series::State(si));
        render_series_chart(app, ua, buf, Series::Control(ci));
    }
}

/// Controller `i`'s line through `pts`, in its colour.
fn trajectory<'a>(app: &App, i: usize, pts: &'a [(f64, f64)]) -> Dataset<'a> {
    Dataset::default()
        .name(app.rows[i].kind.name())
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::new().fg(THEME.controller(i)))
        .data(pts)
}

#[derive(Clone, Copy)]
enum Series {
    State(usize),
    Control(usize),
}

fn render_series_chart(app: &App, area: Rect, buf: &mut Buffer, series: Series) {
    let data: Vec<(usize, Vec<(f64, f64)>)> = app
        .rows
        .iter()
        .enumerate()
        .filter(|(_, r)| r.status() == Status::Ready)
        .map(|(i, r)| {
            let v = match series {
                Series::State(s) => r.state_series(s),
                Series::Control(c) => r.control_series(c),
            };
            let pts = v
                .iter()
                .enumerate()
                .filter(|(_, y)| y.is_finite())
                .map(|(k, &y)| (k as f64, y))
                .collect();
            (i, pts)
        })
        .collect();
    // A control's finite bounds, drawn as lines across the chart.
    let bound_lines: Vec<Vec<(f64, f64)>> = match series {
        Series::Control(c) if app.problem.is_bounded() => {
            let values = range(data.iter().flat_map(|(_, p)| p.iter().map(|q| &q.1)));
            let (lo, hi) = near_bounds(app, c, values);
            [lo, hi]
                .into_iter()
                .flatten()
                .map(|v| vec![(0.0, v), (app.steps as f64, v)])
                .collect()
        }
        _ => Vec::new(),
    };
    let yb = padded(range(
        data.iter()
            .flat_map(|(_, p)| p.iter().map(|q| &q.1))
            .chain(bound_lines.iter().flat_map(|l| l.iter().map(|q| &q.1))),
    ));
    let (xlabels, xb) = stage_labels(app.steps);
    let mut datasets: Vec<Dataset> = bound_lines
        .iter()
        .map(|pts| {
            Dataset::default()
                .marker(Marker::Dot)
                .graph_type(GraphType::Line)
                .style(THEME.dim)
                .data(pts)
        })
        .collect();
    datasets.extend(data.iter().map(|(i, pts)| trajectory(app, *i, pts)));
    let plant = &app.problem.plant;
    let (title, y) = match series {
        Series::State(s) => {
            let name = plant.state_names()[s].to_string();
            (format!(" State {name}_k, this episode "), name)
        }
        Series::Control(c) => {
            let name = plant.control_names()[c].to_string();
            (format!(" Control {name}_k, this episode "), name)
        }
    };
    Chart::new(datasets)
        .block(block(Line::styled(title, THEME.title)))
        .x_axis(chart_axis("k", xb, xlabels))
        .y_axis(chart_axis(&y, yb, axis_labels(yb)))
        .legend_position(Some(LegendPosition::TopRight))
        .hidden_legend_constraints((Constraint::Percentage(40), Constraint::Percentage(80)))
        .render(area, buf);
}

/// The corner of the bounds `xb` x `yb` whose outer third in each direction
/// holds the fewest `points` (the `target` counts as many), for the legend:
/// a phase plane's trajectories and target may lie in any corner.
fn emptiest_corner(
    points: impl Iterator<Item = (f64, f64)>,
    target: (f64, f64),
    xb: [f64; 2],
    yb: [f64; 2],
) -> LegendPosition {
    const TARGET_WEIGHT: usize = 1000;
    let third = |v: f64, b: [f64; 2]| {
        let t = (v - b[0]) / (b[1] - b[0]);
        (t <= 1.0 / 3.0, t >= 2.0 / 3.0)
    };
    // Top-left, top-right, bottom-left, bottom-right.
    let mut counts = [0usize; 4];
    let mut add = |(x, y): (f64, f64), w: usize| {
        let ((left, right), (low, high)) = (third(x, xb), third(y, yb));
        for (i, inside) in [high && left, high && right, low && left, low && right]
            .into_iter()
            .enumerate()
        {
            if inside {
                counts[i] += w;
            }
        }
    };
    for p in points {
        add(p, 1);
    }
    add(target, TARGET_WEIGHT);
    // Ties go to the usual top right first.
    let order = [1, 0, 3, 2];
    let best = order.into_iter().min_by_key(|&i| counts[i]).unwrap_or(1);
    [
        LegendPosition::TopLeft,
        LegendPosition::TopRight,
        LegendPosition::BottomLeft,
        LegendPosition::BottomRight,
    ][best]
}

/// The first two states against each other: each running controller's
/// episode so far in its colour, and the cost's target `x_ref` as a point.
/// A `small` one has no axes (the ranges are in its title, horizontal
/// first) and no legend.
fn render_phase_chart(app: &App, area: Rect, buf: &mut Buffer, small: bool) {
    let data: Vec<(usize, Vec<(f64, f64)>)> = app
        .rows
        .iter()
        .enumerate()
        .filter(|(_, r)| r.status() == Status::Ready)
        .map(|(i, r)| {
            let pts =
                r.x.iter()
                    .map(|x| (x[0], x[1]))
                    .filter(|(a, b)| a.is_finite() && b.is_finite())
                    .collect();
            (i, pts)
        })
        .collect();
    let target = app.problem.cost.x_ref();
    let target = [(target[0], target[1])];
    let xs = data
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| &q.0))
        .chain([&target[0].0]);
    let ys = data
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| &q.1))
        .chain([&target[0].1]);
    let (xb, yb) = (padded(range(xs)), padded(range(ys)));
    let mut datasets: Vec<Dataset> = data
        .iter()
        .map(|(i, pts)| trajectory(app, *i, pts))
        .collect();
    datasets.push(
        Dataset::default()
            .name("x_ref")
            .marker(Marker::Dot)
            .graph_type(GraphType::Scatter)
            .style(THEME.title)
            .data(&target),
    );
    let names = app.problem.plant.state_names();
    let (a, b) = (names[0], names[1]);
    if small {
        let r = |v: [f64; 2]| format!("{} … {}", fmt_num(v[0], 3), fmt_num(v[1], 3));
        let title = format!(" Phase plane: {a} {}, {b} {} · Tab: larger ", r(xb), r(yb));
        Chart::new(datasets)
            .block(block(Line::styled(title, THEME.title)))
            .x_axis(Axis::default().bounds(xb))
            .y_axis(Axis::default().bounds(yb))
            .legend_position(None)
            .render(area, buf);
        return;
    }
    let title = format!(" Phase plane ({a}, {b}), this episode ");
    let points = data.iter().flat_map(|(_, p)| p.iter().copied());
    let legend = emptiest_corner(points, target[0], xb, yb);
    Chart::new(datasets)
        .block(block(Line::styled(title, THEME.title)))
        .x_axis(chart_axis(a, xb, axis_labels(xb)))
        .y_axis(chart_axis(b, yb, axis_labels(yb)))
        .legend_position(Some(legend))
        .hidden_legend_constraints((Constraint::Percentage(40), Constraint::Percentage(80)))
        .render(area, buf);
}
