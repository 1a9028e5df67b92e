//! The f0 editor's state: the text, the cursor and what parsing (as you
//! type) or the plant check (on Enter) says about it. Plain data; the keys
//! that drive it are in [`super::keys`], its overlay in [`super::ui`].

use crate::plant::{Expr, ExprError};

/// What the f0 editor says about its text.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// The text parses (Enter still checks it on the states the problem visits).
    Parses,
    /// A syntax error, as [`Expr::parse`] reports it (byte offsets into the text).
    Syntax(ExprError),
    /// Enter was refused: why (the plant check's message, possibly several
    /// lines). The next edit replaces it.
    Rejected(String),
}

/// The one-line editor of `f0` that `f` opens: the text, the cursor, and
/// what parsing (as you type) or checking (on Enter) says about it.
#[derive(Clone, Debug, PartialEq)]
pub struct F0Editor {
    /// The expression being edited.
    pub text: String,
    /// The cursor, in characters from the start (`0..=` the text's length).
    pub cursor: usize,
    pub verdict: Verdict,
}

impl F0Editor {
    /// The editor on `text`, the cursor at its end.
    pub fn new(text: &str) -> F0Editor {
        let mut e = F0Editor {
            text: text.to_string(),
            cursor: text.chars().count(),
            verdict: Verdict::Parses,
        };
        e.parse();
        e
    }

    fn parse(&mut self) {
        self.verdict = match Expr::parse(&self.text) {
            Ok(_) => Verdict::Parses,
            Err(e) => Verdict::Syntax(e),
        };
    }

    /// Byte offset of character `i`.
    fn byte(&self, i: usize) -> usize {
        self.text
            .char_indices()
            .nth(i)
            .map_or(self.text.len(), |(b, _)| b)
    }

    fn len(&self) -> usize {
        self.text.chars().count()
    }

    /// Inserts `c` at the cursor.
    pub fn insert(&mut self, c: char) {
        let b = self.byte(self.cursor);
        self.text.insert(b, c);
        self.cursor += 1;
        self.parse();
    }

    /// Deletes the character before the cursor (Backspace).
    pub fn backspace(&mut self) {
        if self.cursor > 0 {
            self.cursor -= 1;
            let b = self.byte(self.cursor);
            self.text.remove(b);
            self.parse();
        }
    }

    /// Deletes the character under the cursor (Delete).
    pub fn delete(&mut self) {
        if self.cursor < self.len() {
            let b = self.byte(self.cursor);
            self.text.remove(b);
            self.parse();
        }
    }

    /// Moves the cursor by one character, within the text.
    pub fn move_by(&mut self, right: bool) {
        self.cursor = if right {
            (self.cursor + 1).min(self.len())
        } else {
            self.cursor.saturating_sub(1)
        };
    }

    /// Moves the cursor to the start (Home) or the end (End).
    pub fn move_to_end(&mut self, end: bool) {
        self.cursor = if end { self.len() } else { 0 };
    }

    /// The syntax error's span in characters of the text: `(column, width)`,
    /// width at least 1 (a caret after the text for a missing end).
    pub fn error_span(&self) -> Option<(usize, usize)> {
        let Verdict::Syntax(e) = &self.verdict else {
            return None;
        };
        let end = e.position.saturating_add(e.len);
        let column = self
            .text
            .char_indices()
            .take_while(|&(i, _)| i < e.position)
            .count();
        let width = self
            .text
            .char_indices()
            .filter(|&(i, _)| i >= e.position && i < end)
            .count()
            .max(1);
        Some((column, width))
    }

    /// What the editor says, as text: "ok", the syntax error with the
    /// expression and a caret line under the offending span, or why Enter
    /// was refused.
    pub fn feedback(&self) -> String {
        match &self.verdict {
            Verdict::Parses => "ok".to_string(),
            Verdict::Syntax(e) => e.render(&self.text),
            Verdict::Rejected(m) => m.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f0_editor_moves_and_edits_by_characters() {
        let mut e = F0Editor::new("2*x");
        assert_eq!((e.cursor, &e.verdict), (3, &Verdict::Parses));
        e.move_to_end(false);
        e.insert('π');
        e.insert('*');
        assert_eq!(e.text, "π*2*x");
        assert_eq!(e.cursor, 2);
        e.move_by(false);
        e.backspace();
        assert_eq!((e.text.as_str(), e.cursor), ("*2*x", 0));
        e.backspace();
        assert_eq!(e.text, "*2*x", "nothing before the cursor");
        assert_eq!(e.error_span(), Some((0, 1)));
        e.delete();
        assert_eq!((e.text.as_str(), &e.verdict), ("2*x", &Verdict::Parses));
        e.move_to_end(true);
        e.delete();
        e.move_by(true);
        assert_eq!((e.text.as_str(), e.cursor), ("2*x", 3));
        // A missing end: the caret goes after the text.
        e.insert('*');
        assert_eq!(e.error_span(), Some((4, 1)));
        assert!(e.feedback().ends_with("    ^"), "{}", e.feedback());
    }
}
