//! The dashboard's colours and styles, in one place.

use ratatui::style::{Color, Modifier, Style};

use crate::controller::ControllerKind;
use crate::palette::{self, Named};

/// Styles of the dashboard. Named terminal colours only, so it reads the same
/// in 16-colour terminals, tmux and true-colour ones.
pub struct Theme {
    pub brand: Style,
    pub header: Style,
    pub value: Style,
    pub running: Style,
    pub paused: Style,
    pub tab: Style,
    pub tab_active: Style,
    pub border: Style,
    pub title: Style,
    pub column: Style,
    pub dim: Style,
    pub key: Style,
    pub hint: Style,
    pub message: Style,
    pub best: Style,
    pub error: Style,
    pub axis: Style,
    pub grid_dummy: Style,
    pub popup: Style,
    /// "ok" in the f0 editor: calm, not a highlight.
    pub ok: Style,
    /// The f0 editor's cursor cell.
    pub cursor: Style,
    /// One colour per stage k of the value view.
    pub stages: [Color; 7],
}

impl Theme {
    /// The colour of controller `i` (its position in `ControllerKind::ALL`),
    /// from the shared palette ([`crate::palette`]).
    pub fn controller(&self, i: usize) -> Color {
        let kinds = ControllerKind::ALL;
        match palette::colour(kinds[i % kinds.len()]).named {
            Named::Cyan => Color::Cyan,
            Named::Yellow => Color::Yellow,
            Named::LightMagenta => Color::LightMagenta,
            Named::LightGreen => Color::LightGreen,
            Named::LightRed => Color::LightRed,
            Named::LightBlue => Color::LightBlue,
            Named::Magenta => Color::Magenta,
            Named::Green => Color::Green,
            Named::LightYellow => Color::LightYellow,
            Named::Red => Color::Red,
            Named::White => Color::White,
        }
    }

    /// The colour of stage `k` in the value view.
    pub fn stage(&self, k: usize) -> Color {
        self.stages[k % self.stages.len()]
    }
}

pub const THEME: Theme = Theme {
    brand: Style::new()
        .fg(Color::Black)
        .bg(Color::Cyan)
        .add_modifier(Modifier::BOLD),
    header: Style::new().fg(Color::Gray),
    value: Style::new().fg(Color::White).add_modifier(Modifier::BOLD),
    running: Style::new().fg(Color::Green).add_modifier(Modifier::BOLD),
    paused: Style::new()
        .fg(Color::Black)
        .bg(Color::Yellow)
        .add_modifier(Modifier::BOLD),
    tab: Style::new().fg(Color::Gray),
    tab_active: Style::new()
        .fg(Color::Black)
        .bg(Color::White)
        .add_modifier(Modifier::BOLD),
    border: Style::new().fg(Color::DarkGray),
    title: Style::new().fg(Color::White).add_modifier(Modifier::BOLD),
    column: Style::new()
        .fg(Color::Gray)
        .add_modifier(Modifier::UNDERLINED),
    dim: Style::new().fg(Color::DarkGray),
    key: Style::new().fg(Color::Black).bg(Color::Gray),
    hint: Style::new().fg(Color::Gray),
    message: Style::new().fg(Color::Yellow).add_modifier(Modifier::BOLD),
    best: Style::new().fg(Color::Green).add_modifier(Modifier::BOLD),
    error: Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
    axis: Style::new().fg(Color::Gray),
    grid_dummy: Style::new().fg(Color::Gray),
    popup: Style::new().fg(Color::White).bg(Color::Black),
    ok: Style::new().fg(Color::Green),
    cursor: Style::new().fg(Color::Black).bg(Color::White),
    stages: [
        Color::LightBlue,
        Color::Cyan,
        Color::LightGreen,
        Color::Yellow,
        Color::LightRed,
        Color::LightMagenta,
        Color::White,
    ],
};
