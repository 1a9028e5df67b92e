//! Progress of a shard for both audiences: on a terminal one progress bar
//! (cells done/total and an ETA, redrawn in place, advanced by Monte-Carlo
//! runs so the ETA moves within a cell too); in a batch log (stderr not a
//! terminal) one line per finished cell with its wall time.

use std::io::{IsTerminal, Write};

use super::Cell;

/// Where progress goes.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    quiet: bool,
    /// Work items (runs x initial states) of each cell to run, and their sums
    /// before it.
    items: Vec<u64>,
    before: Vec<u64>,
    cells: usize,
    done: usize,
}

impl Progress {
    /// A bar when stderr is a terminal (and not quiet), else log lines
    /// (none when quiet, errors excepted).
    pub fn new(quiet: bool) -> Progress {
        let terminal = std::io::stderr().is_terminal();
        Progress::with(quiet, terminal && !quiet)
    }

    /// `bar`: draw a bar instead of log lines.
    pub fn with(quiet: bool, bar: bool) -> Progress {
        let bar = bar.then(|| {
            let b = indicatif::ProgressBar::hidden();
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "sweep [{bar:36}] {msg} {elapsed_precise} (eta {eta})",
            ) {
                b.set_style(style.progress_chars("=> "));
            }
            b
        });
        Progress {
            bar,
            quiet,
            items: Vec::new(),
            before: Vec::new(),
            cells: 0,
            done: 0,
        }
    }

    /// A line of the log (above the bar on a terminal).
    pub fn log(&self, line: &str) {
        if self.quiet {
            return;
        }
        match &self.bar {
            Some(b) if !b.is_hidden() => b.println(format!("mpclab sweep: {line}")),
            _ => {
                let mut err = std::io::stderr().lock();
                let _ = writeln!(err, "mpclab sweep: {line}");
            }
        }
    }

    /// The cells about to run.
    pub fn start(&mut self, todo: &[&Cell]) {
        self.items = todo
            .iter()
            .map(|c| (c.config.runs * c.config.x0.len()) as u64)
            .collect();
        self.before = self
            .items
            .iter()
            .scan(0, |acc, &n| {
                let b = *acc;
                *acc += n;
                Some(b)
            })
            .collect();
        self.cells = todo.len();
        self.done = 0;
        if let Some(b) = &self.bar {
            b.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            b.set_length(self.items.iter().sum::<u64>().max(1));
            b.set_position(0);
            b.set_message(self.message());
        }
    }

    fn message(&self) -> String {
        format!("cells {}/{}", self.done, self.cells)
    }

    /// Items `done` of `total` of cell `k` (from the Monte-Carlo collector).
    pub fn items(&self, k: usize, done: usize, _total: usize) {
        if let Some(b) = &self.bar {
            if done % 16 == 0 {
                b.set_position(self.before[k] + done as u64);
            }
        }
    }

    /// Cell `k` finished after `secs`, with an error message if it failed.
    pub fn cell_finished(&mut self, k: usize, cell: &Cell, secs: f64, error: Option<&str>) {
        self.done += 1;
        match &self.bar {
            Some(b) => {
                b.set_position(self.before[k] + self.items[k]);
                b.set_message(self.message());
                if let Some(e) = error {
                    b.println(format!(
                        "mpclab sweep: cell {} ({}) failed: {e}",
                        cell.id,
                        cell.describe()
                    ));
                }
            }
            None => {
                if self.quiet && error.is_none() {
                    return;
                }
                let what = match error {
                    None => format!("done in {secs:.2} s"),
                    Some(e) => format!("FAILED after {secs:.2} s: {e}"),
                };
                let mut err = std::io::stderr().lock();
                let _ = writeln!(
                    err,
                    "mpclab sweep: [{}/{}] cell {} ({}) {what}",
                    self.done,
                    self.cells,
                    cell.id,
                    cell.describe()
                );
            }
        }
    }

    pub fn finish(&mut self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
