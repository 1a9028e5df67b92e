//! The header line: brand, plant and f0, the parameters, the run state and
//! the view tabs (whose columns the click regions reuse).

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::Widget;

use super::format::{fmt_param, one_line, str_width, truncate};
use crate::tui::app::{App, View};
use crate::tui::theme::THEME;

/// The narrowest `f0` the header shows (with its "…"); below, it is left out.
const MIN_F0_WIDTH: usize = 4;

/// The header line and, where the tabs fit, their column ranges. The plant's
/// f0 goes in full when it fits (the brand goes first), else cut with "…";
/// the parameters and the run state on its right always keep their place.
pub(super) fn header_line(app: &App, width: u16) -> (Line<'static>, Vec<(View, u16, u16)>) {
    let p = &app.problem;
    let name = Span::styled(p.plant.name().to_string(), THEME.value);
    let params = params(app);
    let state = run_state(app);
    let brand = Span::styled(" mpclab ", THEME.brand);
    let w = width as usize;
    let base = name.width() + width_of(&params) + state.width();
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
        spans.push(brand);
        spans.push(Span::raw(" "));
    }
    spans.push(name);
    if let Some((label, f0)) = f0_spans {
        spans.push(Span::styled(label, THEME.header));
        spans.push(Span::styled(f0, THEME.value));
    }
    spans.extend(params);
    spans.push(state);
    let ranges = push_tabs(app, &mut spans, w);
    (Line::from(spans), ranges)
}

/// Cells the spans take.
fn width_of(spans: &[Span]) -> usize {
    spans.iter().map(Span::width).sum()
}

/// The problem's parameters, the seed and the position in the episode.
fn params(app: &App) -> Vec<Span<'static>> {
    let p = &app.problem;
    vec![
        Span::styled(" σ=", THEME.header),
        Span::styled(fmt_param(p.noise.std()[0]), THEME.value),
        Span::styled(" N=", THEME.header),
        Span::styled(p.horizon.to_string(), THEME.value),
        Span::styled(" a=", THEME.header),
        Span::styled(fmt_param(p.cost.a()), THEME.value),
        Span::styled(" c=", THEME.header),
        Span::styled(fmt_param(p.cost.c()), THEME.value),
        Span::styled(" x0=", THEME.header),
        Span::styled(fmt_param(app.x0.first()), THEME.value),
        Span::styled(" seed=", THEME.header),
        Span::styled(app.seed.to_string(), THEME.value),
        Span::styled(" │ ", THEME.border),
        Span::styled("episode ", THEME.header),
        Span::styled((app.episode + 1).to_string(), THEME.value),
        Span::styled(" k ", THEME.header),
        Span::styled(format!("{}/{}", app.k, app.steps), THEME.value),
        Span::styled(" │ ", THEME.border),
    ]
}

/// Running or paused, at which speed.
fn run_state(app: &App) -> Span<'static> {
    let speed = match app.speed_steps_per_second() {
        Some(s) => format!("{s}/s"),
        None => "max".to_string(),
    };
    if app.paused {
        Span::styled(format!(" ⏸ paused ({speed}) "), THEME.paused)
    } else {
        Span::styled(format!("▶ {speed}"), THEME.running)
    }
}

/// The view tabs, right-aligned after `spans` in a line of `w` cells if
/// they fit (with two cells to spare), and their column ranges.
fn push_tabs(app: &App, spans: &mut Vec<Span<'static>>, w: usize) -> Vec<(View, u16, u16)> {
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
    let used = width_of(spans);
    let tabs_width = width_of(&tabs) + tabs.len().saturating_sub(1);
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
    ranges
}

pub(super) fn render_header(app: &App, area: Rect, buf: &mut Buffer) {
    let (line, _) = header_line(app, area.width);
    line.render(area, buf);
}
