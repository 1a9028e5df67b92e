//! Rendering: `impl Widget for &App`, one widget per view ([`LiveView`],
//! [`ValueView`]), the help overlay, the f0 editor's overlay and the "too
//! small" screen. Rendering only reads the [`App`]. [`click_regions`] gives
//! the event loop the same layout, so that it can resolve a click to a
//! [`Target`] before the app sees it.
//!
//! - [`header`]: the top line and its view tabs;
//! - [`live`], [`value`]: the two views;
//! - [`help`]: the help overlay and the hint bar;
//! - [`editor`]: the f0 editor's overlay;
//! - [`chart`], [`format`]: what the charts share, and numbers and text
//!   fitted to cells.

mod chart;
mod editor;
mod format;
mod header;
mod help;
mod live;
mod value;

use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Text};
use ratatui::widgets::{Block, BorderType, Borders, Paragraph, Widget, Wrap};

pub use editor::EditorOverlay;
pub use format::{fmt_num, fmt_time, sparkline};
pub use help::{keys_for, HelpOverlay, KEYS, VECTOR_KEYS};
pub use live::{live_layout, LiveChart, LiveLayout, LiveView, PhaseView};
pub use value::ValueView;

use super::app::{App, ControllerRow, Target, View};
use super::theme::THEME;

/// The smallest terminal the dashboard lays out.
pub const MIN_WIDTH: u16 = 80;
pub const MIN_HEIGHT: u16 = 24;
/// Width of the controller-name column (the longest name, `spline-ut-scaled`).
const NAME_WIDTH: u16 = 16;

impl Widget for &App {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
            TooSmall.render(area, buf);
            return;
        }
        let [header, body, hints] = screen_layout(area);
        header::render_header(self, header, buf);
        match self.view {
            View::Live => LiveView(self).render(body, buf),
            View::Phase => PhaseView(self).render(body, buf),
            View::Value => ValueView(self).render(body, buf),
        }
        help::render_hints(self, hints, buf);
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

/// Where a click means something on a screen of size `area`, as the frame
/// drawn at that size lays it out: the view tabs in the header and, in the
/// live view, the controller rows of both tables (inside their borders).
/// None while an overlay is open or the screen is too small. The first
/// region containing a cell is what a click there hits.
pub fn click_regions(area: Rect, app: &App) -> Vec<(Rect, Target)> {
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT || app.help || app.editor.is_some() {
        return Vec::new();
    }
    let [header, body, _] = screen_layout(area);
    let (_, tabs) = header::header_line(app, header.width);
    let mut regions: Vec<(Rect, Target)> = tabs
        .into_iter()
        .map(|(v, a, b)| (Rect::new(header.x + a, header.y, b - a, 1), Target::Tab(v)))
        .collect();
    if app.view != View::Live {
        return regions;
    }
    let l = live_layout(body, app);
    for (table, height) in [(l.trajectories, l.row_height), (l.stats, 1)] {
        let first = table.y + 2; // border and column titles
        let (shown, _, _) = live::shown_rows(app, live::table_capacity(table.height, height));
        for (j, &i) in shown.iter().enumerate() {
            let y = first + j as u16 * height;
            let last = table.bottom().saturating_sub(1);
            if y >= last {
                break;
            }
            let h = height.min(last - y);
            let inner = Rect::new(table.x + 1, y, table.width.saturating_sub(2), h);
            regions.push((inner, Target::Row(i)));
        }
    }
    regions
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

/// A controller's name style: its colour when running, dim when off.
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

/// The position of `row` in [`App::rows`] (its colour index).
fn index_of(app: &App, row: &ControllerRow) -> usize {
    app.rows
        .iter()
        .position(|r| r.kind == row.kind)
        .unwrap_or(0)
}

/// A rounded panel with `title`, as every table and chart has.
fn block(title: Line<'static>) -> Block<'static> {
    Block::new()
        .borders(Borders::ALL)
        .border_type(BorderType::Rounded)
        .border_style(THEME.border)
        .title(title)
}
