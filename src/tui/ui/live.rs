//! The live view: this episode's trajectories, the Monte-Carlo costs and
//! execution times, and the x_k and u_k charts.

use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::Style;
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Cell, Chart, Dataset, GraphType, LegendPosition, Row, Table, Widget};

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
/// rows shows, and how many switched-on rows lie above and below the window:
/// every row when all fit; else the switched-on ones (condensed), with the
/// first switched-off ones filling any room left (so a row just switched off
/// stays in view); and when even the switched-on ones do not fit, a window of
/// them from [`App::row_scroll`].
pub fn shown_rows(app: &App, capacity: usize) -> (Vec<usize>, usize, usize) {
    if app.rows.len() <= capacity {
        return ((0..app.rows.len()).collect(), 0, 0);
    }
    let on: Vec<usize> = (0..app.rows.len())
        .filter(|&i| app.rows[i].enabled)
        .collect();
    if on.len() <= capacity {
        let room = capacity - on.len();
        let mut shown: Vec<usize> = (0..app.rows.len())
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

/// The rows a table of height `height` (borders and column titles included) has room for.
pub fn table_capacity(height: u16) -> usize {
    height.saturating_sub(3) as usize
}

/// The title note of a table whose rows were condensed or scrolled.
fn window_note(app: &App, shown: usize, above: usize, below: usize) -> Option<String> {
    let off = app.rows.iter().filter(|r| !r.enabled).count();
    if above + below > 0 {
        Some(format!(
            " {}-{} of {} on, PgUp/PgDn ",
            above + 1,
            above + shown,
            above + shown + below
        ))
    } else if shown < app.rows.len() && off > 0 {
        Some(format!(" {off} off hidden "))
    } else {
        None
    }
}

/// Where the live view's parts go.
pub struct LiveLayout {
    pub trajectories: Rect,
    pub stats: Rect,
    /// The x_k and u_k charts, when there is room.
    pub charts: Option<[Rect; 2]>,
}

/// Fixed columns of the trajectory table: key 1, name, x, u, cost (7 each),
/// 7 gaps and 2 borders; the rest goes to the three sparklines.
const TRAJECTORY_FIXED: u16 = 1 + NAME_WIDTH + 7 + 7 + 7 + 7 + 2;

/// The live view's layout for `n` controllers and `steps` per episode in
/// `body`: the two tables side by side when both fit at full width. The
/// tables get room for every row where the height allows, else for as many
/// as fit ([`shown_rows`] picks them); the charts only get what is left.
pub fn live_layout(body: Rect, n: usize, steps: usize) -> LiveLayout {
    let sparks = 3 * (steps.min(200) as u16 + 1);
    let traj_w = TRAJECTORY_FIXED + sparks;
    let side = body.width >= traj_w + STATS_WIDTH;
    let room = if side { body.height } else { body.height / 2 };
    let rows = n.min(room.saturating_sub(3).max(1) as usize);
    let table_h = rows as u16 + 3;
    if side {
        let [top, rest] =
            Layout::vertical([Constraint::Length(table_h), Constraint::Fill(1)]).areas(body);
        let [t, s] =
            Layout::horizontal([Constraint::Length(traj_w), Constraint::Fill(1)]).areas(top);
        LiveLayout {
            trajectories: t,
            stats: s,
            charts: charts_layout(rest),
        }
    } else {
        let [t, s, rest] = Layout::vertical([
            Constraint::Length(table_h),
            Constraint::Length(table_h),
            Constraint::Fill(1),
        ])
        .areas(body);
        LiveLayout {
            trajectories: t,
            stats: s,
            charts: charts_layout(rest),
        }
    }
}

fn charts_layout(rest: Rect) -> Option<[Rect; 2]> {
    (rest.height >= 8).then(|| {
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(rest)
    })
}

/// The live view: this episode's trajectories, the Monte-Carlo costs and the
/// execution times, and (with room) the x_k and u_k charts.
pub struct LiveView<'a>(pub &'a App);

impl Widget for LiveView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let l = live_layout(area, app.rows.len(), app.steps);
        render_trajectories(app, l.trajectories, buf);
        render_stats(app, l.stats, buf);
        if let Some([xa, ua]) = l.charts {
            render_series_chart(app, xa, buf, Series::State);
            render_series_chart(app, ua, buf, Series::Control);
        }
    }
}

fn header_right(s: &'static str) -> Cell<'static> {
    Cell::from(Line::from(s).alignment(Alignment::Right))
}

fn status_cell(row: &ControllerRow) -> Option<Cell<'static>> {
    match row.status() {
        Status::Ready => None,
        Status::Off => Some(Cell::from(Span::styled("off", THEME.dim))),
        Status::Building => Some(Cell::from(Span::styled("building…", THEME.message))),
        Status::Failed(m) => Some(Cell::from(Span::styled(
            format!("failed: {m}"),
            THEME.error,
        ))),
    }
}

/// Controller `i`'s row of the trajectory table: its status, or sparklines
/// of x, u and g on the shared `scales` (`sw` cells each) with the last
/// values and the cost so far.
fn trajectory_row(app: &App, i: usize, scales: [Option<(f64, f64)>; 3], sw: usize) -> Row<'static> {
    let r = &app.rows[i];
    let key = Cell::from(Span::styled(toggle_key(i), THEME.hint));
    let name = Cell::from(Span::styled(r.kind.name(), controller_style(app, i)));
    if let Some(c) = status_cell(r) {
        return Row::new(vec![key, name, c]);
    }
    let color = Style::new().fg(THEME.controller(i));
    let sp = |v: &[f64], rg: Option<(f64, f64)>| {
        let (lo, hi) = rg.unwrap_or((0.0, 1.0));
        Cell::from(Span::styled(sparkline(v, lo, hi, sw), color))
    };
    let (x, u) = r
        .last_decision()
        .map_or((f64::NAN, f64::NAN), |(x, u)| (x.first(), u.first()));
    let num = |v: f64, s: usize| Line::from(fmt_num(v, s)).alignment(Alignment::Right);
    let cost = if r.u.is_empty() { f64::NAN } else { r.cost };
    let [xr, ur, gr] = scales;
    Row::new(vec![
        key,
        name,
        sp(&r.state_series(0), xr),
        Cell::from(num(x, 3)),
        sp(&r.control_series(0), ur),
        Cell::from(num(u, 3)),
        sp(&r.g, gr),
        Cell::from(num(cost, 4)),
    ])
}

fn render_trajectories(app: &App, area: Rect, buf: &mut Buffer) {
    let running: Vec<&ControllerRow> = app
        .rows
        .iter()
        .filter(|r| r.status() == Status::Ready)
        .collect();
    let xr = range(running.iter().flat_map(|r| r.x.iter().map(|x| &x[0])));
    let ur = range(running.iter().flat_map(|r| r.u.iter().map(|u| &u[0])));
    let gr = range(running.iter().flat_map(|r| r.g.iter())).map(|(_, hi)| (0.0, hi));
    let spark =
        (area.width.saturating_sub(TRAJECTORY_FIXED) / 3).clamp(3, app.steps.min(200) as u16 + 1);
    let sw = spark as usize;
    let header = Row::new([
        Cell::from(""),
        Cell::from("controller"),
        Cell::from("x_k"),
        header_right("x"),
        Cell::from("u_k"),
        header_right("u"),
        Cell::from("g_k"),
        header_right("cost"),
    ])
    .style(THEME.column);
    let (shown, above, below) = shown_rows(app, table_capacity(area.height));
    let note = window_note(app, shown.len(), above, below);
    let rows = shown
        .iter()
        .map(|&i| trajectory_row(app, i, [xr, ur, gr], sw));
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
    let title = Line::from(title);
    let bottom = Line::styled(
        format!(
            " scales shared: x {} … {} · u {} … {} ",
            fmt_num(xr.map_or(f64::NAN, |r| r.0), 3),
            fmt_num(xr.map_or(f64::NAN, |r| r.1), 3),
            fmt_num(ur.map_or(f64::NAN, |r| r.0), 3),
            fmt_num(ur.map_or(f64::NAN, |r| r.1), 3),
        ),
        THEME.dim,
    );
    Table::new(
        rows,
        [
            Constraint::Length(1),
            Constraint::Length(NAME_WIDTH),
            Constraint::Length(spark),
            Constraint::Length(7),
            Constraint::Length(spark),
            Constraint::Length(7),
            Constraint::Length(spark),
            Constraint::Length(7),
        ],
    )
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
        right(fmt_time(r.built)),
    ])
}

fn render_stats(app: &App, area: Rect, buf: &mut Buffer) {
    let init = app.init_median();
    let best = app.best_mean();
    let header = Row::new(
        std::iter::once(Cell::from("controller")).chain(
            [
                "n", "mean", "±se", "gap", "step", "×init", "thesis", "build",
            ]
            .into_iter()
            .map(header_right),
        ),
    )
    .style(THEME.column);
    let (shown, above, below) = shown_rows(app, table_capacity(area.height));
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
    let note = if init.is_none() {
        " switch init on for the ×init column "
    } else {
        " step: median decide() time · thesis: MATLAB 7.1, sine, its init literal "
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

#[derive(Clone, Copy)]
enum Series {
    State,
    Control,
}

fn render_series_chart(app: &App, area: Rect, buf: &mut Buffer, series: Series) {
    let data: Vec<(usize, Vec<(f64, f64)>)> = app
        .rows
        .iter()
        .enumerate()
        .filter(|(_, r)| r.status() == Status::Ready)
        .map(|(i, r)| {
            let v = match series {
                Series::State => r.state_series(0),
                Series::Control => r.control_series(0),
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
    let yb = padded(range(data.iter().flat_map(|(_, p)| p.iter().map(|q| &q.1))));
    let (xlabels, xb) = stage_labels(app.steps);
    let datasets = data
        .iter()
        .map(|(i, pts)| {
            Dataset::default()
                .name(app.rows[*i].kind.name())
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::new().fg(THEME.controller(*i)))
                .data(pts)
        })
        .collect();
    let (title, y) = match series {
        Series::State => (" State x_k, this episode ", "x"),
        Series::Control => (" Control u_k, this episode ", "u"),
    };
    Chart::new(datasets)
        .block(block(Line::styled(title, THEME.title)))
        .x_axis(chart_axis("k", xb, xlabels))
        .y_axis(chart_axis(y, yb, axis_labels(yb)))
        .legend_position(Some(LegendPosition::TopRight))
        .hidden_legend_constraints((Constraint::Percentage(40), Constraint::Percentage(80)))
        .render(area, buf);
}
