//! Rendering: `impl Widget for &App`, one widget per view ([`LiveView`],
//! [`ValueView`]), the help overlay and the "too small" screen. Rendering
//! only reads the [`App`]; the layout functions are shared with mouse
//! hit-testing.

use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span, Text};
use ratatui::widgets::{
    Axis, Block, BorderType, Borders, Cell, Chart, Clear, Dataset, GraphType, LegendPosition,
    Paragraph, Row, Table, Widget, Wrap,
};

use super::app::{App, ControllerRow, F0Editor, Status, Verdict, View};
use super::theme::THEME;

/// The smallest terminal the dashboard lays out.
pub const MIN_WIDTH: u16 = 80;
pub const MIN_HEIGHT: u16 = 24;
/// Width of the Monte-Carlo and timing table.
const STATS_WIDTH: u16 = 80;
/// Width of the controller-name column (the longest name, `spline-ut-scaled`).
const NAME_WIDTH: u16 = 16;

impl Widget for &App {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
            TooSmall.render(area, buf);
            return;
        }
        let [header, body, hints] = screen_layout(area);
        render_header(self, header, buf);
        match self.view {
            View::Live => LiveView(self).render(body, buf),
            View::Value => ValueView(self).render(body, buf),
        }
        render_hints(self, hints, buf);
        if self.help {
            HelpOverlay(self).render(area, buf);
        }
        if self.editor.is_some() {
            EditorOverlay(self).render(area, buf);
        }
    }
}

fn screen_layout(area: Rect) -> [Rect; 3] {
    Layout::vertical([
        Constraint::Length(1),
        Constraint::Fill(1),
        Constraint::Length(1),
    ])
    .areas(area)
}

/// What a mouse click at a screen cell means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hit {
    /// A controller's row (its index in `ControllerKind::ALL`).
    Row(usize),
    /// A view tab in the header.
    Tab(View),
}

/// What is at `(col, row)` on a screen of size `area`.
pub fn hit_test(app: &App, area: Rect, col: u16, row: u16) -> Option<Hit> {
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT || app.help || app.editor.is_some() {
        return None;
    }
    let [header, body, _] = screen_layout(area);
    if row == header.y {
        let (_, tabs) = header_line(app, header.width);
        return tabs
            .into_iter()
            .find(|&(_, a, b)| col >= header.x + a && col < header.x + b)
            .map(|(v, _, _)| Hit::Tab(v));
    }
    if app.view != View::Live {
        return None;
    }
    let l = live_layout(body, app.rows.len(), app.steps);
    [l.trajectories, l.stats]
        .into_iter()
        .filter(|r| col > r.x && col < r.right() - 1)
        .find_map(|r| {
            let first = r.y + 2; // border and column titles
            (row >= first && row < first + app.rows.len() as u16 && row < r.bottom() - 1)
                .then(|| Hit::Row((row - first) as usize))
        })
}

// ---------------------------------------------------------------- formatting

/// `v` with `sig` significant digits; "—" for non-finite values.
pub fn fmt_num(v: f64, sig: usize) -> String {
    if !v.is_finite() {
        return "—".to_string();
    }
    if v == 0.0 {
        return "0".to_string();
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-3..6).contains(&mag) {
        return format!("{:.*e}", sig.saturating_sub(1), v);
    }
    let decimals = (sig as i32 - 1 - mag).max(0) as usize;
    format!("{v:.decimals$}")
}

/// A time ratio in at most 5 characters.
fn fmt_ratio(r: f64) -> String {
    if !r.is_finite() {
        "—".to_string()
    } else if r >= 100.0 {
        format!("{r:.0}")
    } else if r >= 10.0 {
        format!("{r:.1}")
    } else if r >= 0.995 {
        format!("{r:.2}")
    } else {
        format!("{r:.3}")
    }
}

fn fmt_opt(v: Option<f64>, sig: usize) -> String {
    v.map_or_else(|| "—".to_string(), |v| fmt_num(v, sig))
}

/// A parameter as typed: shortest round-trip form ("0.2", "2", "-10").
fn fmt_param(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        "—".to_string()
    }
}

/// A duration in seconds, in µs, ms or s, with no space before the unit.
///
/// Not [`crate::report::duration`]: that one writes "80.0 µs" and goes down
/// to ns, for reports; the dashboard's 7-cell step and build columns want
/// this narrower form ("80.0µs", and "120µs" without the decimal from 100 µs
/// on), which the snapshots pin.
pub fn fmt_time(s: Option<f64>) -> String {
    match s {
        Some(s) if s.is_finite() && s >= 0.0 => {
            if s < 1e-4 {
                format!("{:.1}µs", s * 1e6)
            } else if s < 1e-3 {
                format!("{:.0}µs", s * 1e6)
            } else if s < 1.0 {
                format!("{:.2}ms", s * 1e3)
            } else {
                format!("{s:.2}s")
            }
        }
        _ => "—".to_string(),
    }
}

const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];

/// A one-line sparkline of the last `width` values on the scale `[lo, hi]`
/// (shared by all controllers, so rows compare).
pub fn sparkline(values: &[f64], lo: f64, hi: f64, width: usize) -> String {
    let start = values.len().saturating_sub(width);
    values[start..]
        .iter()
        .map(|&v| {
            if !v.is_finite() {
                ' '
            } else if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
                BARS[3]
            } else {
                let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
                BARS[((t * 7.0).round() as usize).min(7)]
            }
        })
        .collect()
}

/// `[min, max]` of the finite values, if any.
fn range<'a>(values: impl IntoIterator<Item = &'a f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, &v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Chart bounds around `[lo, hi]` with a margin, never empty.
fn padded(r: Option<(f64, f64)>) -> [f64; 2] {
    let (lo, hi) = r.unwrap_or((-1.0, 1.0));
    let span = hi - lo;
    let pad = if span > 1e-12 {
        0.05 * span
    } else {
        0.5 * lo.abs().max(1.0)
    };
    [lo - pad, hi + pad]
}

/// A chart axis in the theme's style: title, bounds and tick labels.
fn chart_axis<'a>(title: &'a str, bounds: [f64; 2], labels: Vec<Line<'a>>) -> Axis<'a> {
    Axis::default()
        .title(title)
        .style(THEME.axis)
        .bounds(bounds)
        .labels(labels)
}

/// Three labels (ends and middle) with as many decimals as the span needs.
fn axis_labels(b: [f64; 2]) -> Vec<Line<'static>> {
    let span = (b[1] - b[0]).abs();
    let decimals = if span > 0.0 && span.is_finite() {
        (2 - span.log10().floor() as i32).clamp(0, 6) as usize
    } else {
        2
    };
    let mid = 0.5 * (b[0] + b[1]);
    [b[0], mid, b[1]]
        .into_iter()
        .map(|v| {
            let s = format!("{v:.decimals$}");
            // "-0.00" reads as a sign error
            Line::from(if s.trim_start_matches(['-', '0', '.']).is_empty() {
                s.trim_start_matches('-').to_string()
            } else {
                s
            })
        })
        .collect()
}

/// Integer labels for a step axis 0..=n: the ends, and the middle when it
/// is an integer (ratatui spreads labels evenly, so only these sit right).
fn stage_labels(n: usize) -> (Vec<Line<'static>>, [f64; 2]) {
    let mut labels = vec![Line::from("0")];
    if n % 2 == 0 && n > 0 {
        labels.push(Line::from((n / 2).to_string()));
    }
    labels.push(Line::from(n.to_string()));
    (labels, [0.0, n.max(1) as f64])
}

fn controller_style(app: &App, kind_index: usize) -> Style {
    let row = &app.rows[kind_index];
    if row.enabled {
        Style::new()
            .fg(THEME.controller(kind_index))
            .add_modifier(Modifier::BOLD)
    } else {
        THEME.dim
    }
}

fn index_of(app: &App, row: &ControllerRow) -> usize {
    app.rows
        .iter()
        .position(|r| r.kind == row.kind)
        .unwrap_or(0)
}

/// The key that toggles controller `i`: 1..9, then 0.
fn toggle_key(i: usize) -> String {
    match i {
        0..=8 => (i + 1).to_string(),
        9 => "0".to_string(),
        _ => " ".to_string(),
    }
}

// -------------------------------------------------------------------- header

/// Terminal cells `s` takes.
fn str_width(s: &str) -> usize {
    Span::raw(s).width()
}

/// `s` cut to at most `max` cells, ending in "…" when cut.
fn truncate(s: &str, max: usize) -> String {
    if str_width(s) <= max {
        return s.to_string();
    }
    let mut out = String::new();
    let mut used = 0;
    let mut buf = [0u8; 4];
    for c in s.chars() {
        let w = str_width(c.encode_utf8(&mut buf));
        if used + w + 1 > max {
            break;
        }
        out.push(c);
        used += w;
    }
    out.truncate(out.trim_end().len());
    out.push('…');
    out
}

/// `f0` for one line: control characters as spaces, runs of spaces as one.
fn one_line(src: &str) -> String {
    src.split(|c: char| c.is_whitespace() || c.is_control())
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// The narrowest `f0` the header shows (with its "…"); below, it is left out.
const MIN_F0_WIDTH: usize = 4;

/// The header line and, where the tabs fit, their column ranges. The plant's
/// f0 goes in full when it fits (the brand goes first), else cut with "…";
/// the parameters and the run state on its right always keep their place.
fn header_line(app: &App, width: u16) -> (Line<'static>, Vec<(View, u16, u16)>) {
    let p = &app.problem;
    let name = Span::styled(p.plant.name().to_string(), THEME.value);
    let params = vec![
        Span::styled(" σ=", THEME.header),
        Span::styled(fmt_param(p.sigma), THEME.value),
        Span::styled(" N=", THEME.header),
        Span::styled(p.horizon.to_string(), THEME.value),
        Span::styled(" a=", THEME.header),
        Span::styled(fmt_param(p.cost.a), THEME.value),
        Span::styled(" c=", THEME.header),
        Span::styled(fmt_param(p.cost.c), THEME.value),
        Span::styled(" x0=", THEME.header),
        Span::styled(fmt_param(app.x0), THEME.value),
        Span::styled(" seed=", THEME.header),
        Span::styled(app.seed.to_string(), THEME.value),
        Span::styled(" │ ", THEME.border),
        Span::styled("episode ", THEME.header),
        Span::styled((app.episode + 1).to_string(), THEME.value),
        Span::styled(" k ", THEME.header),
        Span::styled(format!("{}/{}", app.k, app.steps), THEME.value),
        Span::styled(" │ ", THEME.border),
    ];
    let speed = match app.speed_steps_per_second() {
        Some(s) => format!("{s}/s"),
        None => "max".to_string(),
    };
    let state = if app.paused {
        Span::styled(format!(" ⏸ paused ({speed}) "), THEME.paused)
    } else {
        Span::styled(format!("▶ {speed}"), THEME.running)
    };
    let brand = Span::styled(" mpclab ", THEME.brand);
    let len = |spans: &[Span]| spans.iter().map(Span::width).sum::<usize>();
    let tabs: Vec<Span> = View::ALL
        .iter()
        .map(|&v| {
            let style = if v == app.view {
                THEME.tab_active
            } else {
                THEME.tab
            };
            Span::styled(format!(" {} ", v.title()), style)
        })
        .collect();
    let w = width as usize;
    let base = name.width() + len(&params) + state.width();
    let f0 = one_line(p.plant.f0_source());
    let full = str_width(" f0 = ") + str_width(&f0);
    let (with_brand, f0_spans) = if base + full + brand.width() < w {
        (true, Some((" f0 = ", f0)))
    } else if base + full <= w {
        (false, Some((" f0 = ", f0)))
    } else {
        let room = w.saturating_sub(base + str_width(" f0="));
        let short =
            (room >= MIN_F0_WIDTH.min(str_width(&f0))).then(|| (" f0=", truncate(&f0, room)));
        (false, short)
    };
    let mut spans = Vec::new();
    if with_brand {
        spans.push(brand.clone());
        spans.push(Span::raw(" "));
    }
    spans.push(name);
    if let Some((label, f0)) = f0_spans {
        spans.push(Span::styled(label, THEME.header));
        spans.push(Span::styled(f0, THEME.value));
    }
    spans.extend(params);
    spans.push(state);
    let used = len(&spans);
    let tabs_width = len(&tabs) + tabs.len().saturating_sub(1);
    let mut ranges = Vec::new();
    if used + 2 + tabs_width <= w {
        let mut x = (w - tabs_width) as u16;
        spans.push(Span::raw(" ".repeat(w - tabs_width - used)));
        for (i, (tab, &v)) in tabs.into_iter().zip(View::ALL.iter()).enumerate() {
            if i > 0 {
                spans.push(Span::raw(" "));
                x += 1;
            }
            let tw = tab.width() as u16;
            ranges.push((v, x, x + tw));
            x += tw;
            spans.push(tab);
        }
    }
    (Line::from(spans), ranges)
}

fn render_header(app: &App, area: Rect, buf: &mut Buffer) {
    let (line, _) = header_line(app, area.width);
    line.render(area, buf);
}

fn render_hints(app: &App, area: Rect, buf: &mut Buffer) {
    let n = app.rows.len();
    let toggle = if n >= 10 {
        "0-9".to_string()
    } else {
        format!("1-{n}")
    };
    let hints: [(&str, &str); 12] = [
        ("?", "help"),
        ("q", "quit"),
        ("space", "pause"),
        (".", "step"),
        (&toggle, "toggle"),
        ("Tab", "view"),
        ("p", "plant"),
        ("s/S", "σ"),
        ("n/N", "horizon"),
        ("-/+", "speed"),
        ("r", "reset"),
        ("f", "f0"),
    ];
    let mut spans = Vec::new();
    for (k, what) in hints {
        spans.push(Span::styled(format!(" {k} "), THEME.key));
        spans.push(Span::styled(format!(" {what} "), THEME.hint));
    }
    Line::from(spans).render(area, buf);
    if let Some(msg) = &app.message {
        let text = format!(" {msg} ");
        let w = (text.chars().count() as u16).min(area.width);
        let r = Rect::new(area.right() - w, area.y, w, 1);
        Clear.render(r, buf);
        Line::styled(text, THEME.message)
            .alignment(Alignment::Right)
            .render(r, buf);
    }
}

// ----------------------------------------------------------------- live view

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
/// `body`: the two tables side by side when both fit at full width.
pub fn live_layout(body: Rect, n: usize, steps: usize) -> LiveLayout {
    let table_h = n as u16 + 3;
    let sparks = 3 * (steps.min(200) as u16 + 1);
    let traj_w = TRAJECTORY_FIXED + sparks;
    if body.width >= traj_w + STATS_WIDTH {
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

fn block(title: Line<'static>) -> Block<'static> {
    Block::new()
        .borders(Borders::ALL)
        .border_type(BorderType::Rounded)
        .border_style(THEME.border)
        .title(title)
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

fn render_trajectories(app: &App, area: Rect, buf: &mut Buffer) {
    let running: Vec<&ControllerRow> = app
        .rows
        .iter()
        .filter(|r| r.status() == Status::Ready)
        .collect();
    let xr = range(running.iter().flat_map(|r| r.x.iter()));
    let ur = range(running.iter().flat_map(|r| r.u.iter()));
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
    let rows = app.rows.iter().enumerate().map(|(i, r)| {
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
        let (x, u) = r.last_decision().unwrap_or((f64::NAN, f64::NAN));
        let num = |v: f64, s: usize| Line::from(fmt_num(v, s)).alignment(Alignment::Right);
        let cost = if r.u.is_empty() { f64::NAN } else { r.cost };
        Row::new(vec![
            key,
            name,
            sp(&r.x, xr),
            Cell::from(num(x, 3)),
            sp(&r.u, ur),
            Cell::from(num(u, 3)),
            sp(&r.g, gr),
            Cell::from(num(cost, 4)),
        ])
    });
    let title = Line::from(vec![
        Span::styled(" This episode ", THEME.title),
        Span::styled(
            format!("({} of {} steps, same noise for all) ", app.k, app.steps),
            THEME.header,
        ),
    ]);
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
    let right = |s: String| Cell::from(Line::from(s).alignment(Alignment::Right));
    let rows = app.rows.iter().enumerate().map(|(i, r)| {
        let name = Cell::from(Span::styled(r.kind.name(), controller_style(app, i)));
        let thesis = right(
            r.kind
                .thesis_relative_time()
                .map_or_else(|| "—".to_string(), |t| format!("{t:.2}")),
        );
        if !r.enabled {
            let mut cells = vec![name, Cell::from(Span::styled("off", THEME.dim))];
            cells.extend((0..5).map(|_| Cell::default()));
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
    });
    let title = Line::from(vec![
        Span::styled(" Monte-Carlo cost ", THEME.title),
        Span::styled(format!("({} episodes) · ", app.episodes_done), THEME.header),
        Span::styled("time per step ", THEME.title),
        Span::styled("vs init (Table 4.3) ", THEME.header),
    ]);
    let note = if init.is_none() {
        " switch init on for the ×init column "
    } else {
        " step: median decide() wall time · thesis: MATLAB 7.1, sine "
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
                Series::State => &r.x,
                Series::Control => &r.u,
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

// ---------------------------------------------------------------- value view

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
            let text = Text::from(vec![
                Line::styled("No value function to show yet.", THEME.title),
                Line::from(""),
                Line::from(
                    "This view shows the spline-family controllers (spline, spline-ut, \
                     spline-ut-scaled): switch one on with its number key (see the live \
                     view), and run (space) or single-step (.).",
                ),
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
        let (x, u) = row.last_decision().unwrap_or((f64::NAN, f64::NAN));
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

fn render_grid_chart(
    stages: &[crate::controller::StageView],
    color: Style,
    area: Rect,
    buf: &mut Buffer,
) {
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

fn render_value_chart(stages: &[crate::controller::StageView], area: Rect, buf: &mut Buffer) {
    let mut curves: Vec<(usize, Vec<(f64, f64)>)> = Vec::new();
    let mut points: Vec<(usize, Vec<(f64, f64)>)> = Vec::new();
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
    Chart::new(datasets)
        .block(
            block(Line::styled(
                " Value functions J_k on G_k^ext (Fig 4.7) ",
                THEME.title,
            ))
            .title_bottom(Line::from(legend)),
        )
        .x_axis(chart_axis("x", xb, axis_labels(xb)))
        .y_axis(chart_axis("J", yb, axis_labels(yb)))
        .legend_position(None)
        .render(area, buf);
}

// ------------------------------------------------------------ help and misc

/// Every key, as the help overlay lists it.
pub const KEYS: [(&str, &str); 18] = [
    ("q  Esc  Ctrl-C", "quit (Esc closes help first)"),
    ("?  F1", "show / hide this help"),
    ("Tab  v", "switch view (live / value function)"),
    ("space", "pause / resume"),
    (".", "single step (pauses)"),
    ("1-9, 0", "switch controller 1..10 on / off"),
    ("p", "switch plant (the built-ins, then yours); resets"),
    ("f", "edit f0: your own plant 'custom' (Enter runs it)"),
    ("s  S", "noise sigma down / up; resets"),
    ("x  X", "initial state x0 down / up; resets"),
    ("a  A", "control weight a halve / double; resets"),
    ("c  C", "target state c down / up; resets"),
    ("n  N", "horizon N down / up (1..12); resets"),
    ("-  +", "slower / faster (1 step/s .. max)"),
    ("r", "reset: episode 1, statistics cleared"),
    ("e", "new seed (fresh noise), reset"),
    ("←  →  [  ]", "value view: previous / next controller"),
    (
        "mouse",
        "click a row: switch it; a tab: open it; wheel: speed",
    ),
];

/// The help overlay: every key, and how the UI itself is doing.
pub struct HelpOverlay<'a>(pub &'a App);

impl Widget for HelpOverlay<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let ui = &self.0.ui;
        let w = area.width.min(78);
        let h = (KEYS.len() as u16 + 4).min(area.height);
        let popup = Rect::new(
            area.x + (area.width - w) / 2,
            area.y + (area.height - h) / 2,
            w,
            h,
        );
        Clear.render(popup, buf);
        let mut lines: Vec<Line> = KEYS
            .iter()
            .map(|(k, what)| {
                Line::from(vec![
                    Span::styled(format!(" {k:<16}"), THEME.message),
                    Span::styled(*what, THEME.popup),
                ])
            })
            .collect();
        let ms = |v: Option<f64>| v.map_or_else(|| "—".to_string(), |v| format!("{v:.1} ms"));
        lines.push(Line::styled(
            format!(
                " UI: {} fps, worst frame gap {}, last key to screen {}",
                ui.fps
                    .map_or_else(|| "—".to_string(), |f| format!("{f:.0}")),
                ms(ui.worst_frame_ms),
                ms(ui.key_latency_ms),
            ),
            THEME.header,
        ));
        lines.push(Line::styled(
            " gap: vs the best mean · ×init: step time / init's · thesis: Table 4.3",
            THEME.header,
        ));
        Paragraph::new(lines)
            .style(THEME.popup)
            .block(
                Block::new()
                    .borders(Borders::ALL)
                    .border_type(BorderType::Double)
                    .border_style(THEME.message)
                    .title(Line::styled(" mpclab keys ", THEME.title))
                    .title_bottom(Line::styled(" ? or Esc closes ", THEME.dim)),
            )
            .render(popup, buf);
    }
}

/// Lines the f0 editor gives a message at most (a plant check's message can
/// be long).
const EDITOR_MESSAGE_LINES: usize = 6;
/// What the f0 editor's input line starts with.
const EDITOR_PROMPT: &str = " f0(x) = ";

/// `text` broken into lines of at most `width` cells: at its newlines, and
/// between words where a line would be too long (a word longer than a line
/// is cut).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let width = width.max(1);
    let mut lines = Vec::new();
    for para in text.lines() {
        let mut line = String::new();
        for word in para.split(' ') {
            let sep = usize::from(!line.is_empty());
            if !line.is_empty() && str_width(&line) + sep + str_width(word) > width {
                lines.push(std::mem::take(&mut line));
            }
            if !line.is_empty() {
                line.push(' ');
            }
            line.push_str(word);
            while str_width(&line) > width {
                let head: String = line.chars().take(width).collect();
                line = line.chars().skip(width).collect();
                lines.push(head);
            }
        }
        lines.push(line);
    }
    lines
}

/// The f0 editor's message lines for an inner width: the syntax error, why
/// Enter was refused, or "ok" and what Enter does.
fn editor_message(app: &App, ed: &F0Editor, width: usize) -> Vec<Line<'static>> {
    let styled = |text: &str| -> Vec<Line<'static>> {
        wrap(text, width.saturating_sub(1))
            .into_iter()
            .take(EDITOR_MESSAGE_LINES)
            .map(|l| Line::styled(format!(" {l}"), THEME.error))
            .collect()
    };
    match &ed.verdict {
        Verdict::Parses => vec![Line::from(vec![
            Span::styled(" ok", THEME.ok),
            Span::styled(
                format!(
                    " · Enter runs it as plant custom: σ={}, the x0 grid of {}",
                    fmt_param(app.problem.sigma),
                    app.problem.plant.name()
                ),
                THEME.dim,
            ),
        ])],
        Verdict::Syntax(e) => styled(&e.message),
        Verdict::Rejected(m) => styled(m),
    }
}

/// Where the f0 editor goes: the bottom rows of the screen, over the hint bar.
fn editor_area(area: Rect, message_lines: usize) -> Rect {
    let h = (message_lines as u16 + 4).min(area.height);
    Rect::new(area.x, area.bottom() - h, area.width, h)
}

/// The f0 editor (`f`), over the bottom of the screen: the expression with
/// its cursor (scrolled to keep the cursor in view), a caret line under a
/// syntax error, and the error, why Enter was refused, or "ok".
pub struct EditorOverlay<'a>(pub &'a App);

impl Widget for EditorOverlay<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.0;
        let Some(ed) = &app.editor else {
            return;
        };
        let inner_w = area.width.saturating_sub(2) as usize;
        let message = editor_message(app, ed, inner_w);
        let r = editor_area(area, message.len());
        Clear.render(r, buf);

        // The visible window of the text: [offset, offset + room) in
        // characters, one cell to spare for the cursor after the end.
        let chars: Vec<char> = ed
            .text
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect();
        let n = chars.len();
        let room = inner_w.saturating_sub(str_width(EDITOR_PROMPT)).max(3);
        let offset = if n < room {
            0
        } else {
            ed.cursor.saturating_sub(room - 2).min(n + 1 - room)
        };
        let mut input = vec![Span::styled(EDITOR_PROMPT, THEME.header)];
        for rel in 0..room {
            let i = offset + rel;
            let more_left = rel == 0 && offset > 0;
            let more_right = rel == room - 1 && i + 1 < n;
            let (c, style) = if more_left || more_right {
                ('…', THEME.dim)
            } else if i < n {
                (chars[i], THEME.value)
            } else {
                (' ', THEME.popup)
            };
            let style = if i == ed.cursor { THEME.cursor } else { style };
            if i > n && i != ed.cursor {
                break;
            }
            input.push(Span::styled(c.to_string(), style));
        }
        let caret = match ed.error_span() {
            Some((col, w)) => {
                let lo = col.max(offset);
                let hi = (col + w).min(offset + room);
                let spaces = str_width(EDITOR_PROMPT) + lo.saturating_sub(offset);
                Line::styled(
                    format!(
                        "{}{}",
                        " ".repeat(spaces),
                        "^".repeat(hi.saturating_sub(lo))
                    ),
                    THEME.error,
                )
            }
            None => Line::default(),
        };
        let mut lines = vec![Line::from(input), caret];
        lines.extend(message);
        Paragraph::new(lines)
            .style(THEME.popup)
            .block(
                Block::new()
                    .borders(Borders::ALL)
                    .border_type(BorderType::Rounded)
                    .border_style(THEME.message)
                    .title(Line::styled(
                        " Your own plant: x_{k+1} = f0(x_k) + u_k + w_k ",
                        THEME.title,
                    ))
                    .title_bottom(Line::styled(
                        " Enter: switch to it · Esc: cancel · ← → Home End: move ",
                        THEME.dim,
                    )),
            )
            .render(r, buf);
    }
}

/// Shown instead of the dashboard when the terminal is below 80x24.
pub struct TooSmall;

impl Widget for TooSmall {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let text = Text::from(vec![
            Line::styled("Terminal too small", THEME.error),
            Line::from(format!(
                "{}x{}: mpclab needs at least {MIN_WIDTH}x{MIN_HEIGHT}.",
                area.width, area.height
            )),
            Line::from("Enlarge the window, or press q to quit."),
        ]);
        let h = 3.min(area.height);
        let r = Rect::new(area.x, area.y + (area.height - h) / 2, area.width, h);
        Paragraph::new(text)
            .alignment(Alignment::Center)
            .wrap(Wrap { trim: true })
            .render(r, buf);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncate_cuts_at_the_width_with_an_ellipsis() {
        assert_eq!(truncate("sin(x)", 6), "sin(x)");
        assert_eq!(truncate("sin(x)", 5), "sin(…");
        assert_eq!(truncate("x + sin(x)", 4), "x +…");
        assert_eq!(truncate("x + sin(x)", 3), "x…", "no space before the …");
        assert_eq!(truncate("π*x*x", 3), "π*…");
        assert!(str_width(&truncate("a very long expression", 7)) <= 7);
    }

    #[test]
    fn one_line_collapses_whitespace() {
        assert_eq!(one_line("  x\t+\n  1 "), "x + 1");
        assert_eq!(one_line("sin(x)"), "sin(x)");
    }

    #[test]
    fn wrap_breaks_between_words_and_at_newlines() {
        assert_eq!(wrap("ab cd ef", 5), vec!["ab cd", "ef"]);
        assert_eq!(wrap("ab\ncd", 10), vec!["ab", "cd"]);
        assert_eq!(wrap("abcdefgh", 3), vec!["abc", "def", "gh"]);
        assert_eq!(wrap("", 3), Vec::<String>::new());
    }
}
