//! `mpclab merge DIR... --out DIR`: every cell of the sweep present exactly
//! once with the configuration the manifest gives it, then one tidy table
//! (`sweep.csv`) in manifest order and the figures (`plots::sweep`). On a missing or
//! conflicting cell nothing is written and every such cell is named.
//!
//! A cell may be in several of the DIRs only as byte-identical files (the
//! same file copied twice, e.g. by syncing a shared directory); two different
//! files for one cell (the cell computed twice) are a conflict, because the
//! merged table could then depend on which one was read.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::cell::{read_cell, COLUMNS};
use super::{Manifest, ManifestCell};
use crate::error::{Error, Result};

/// What was written.
#[derive(Clone, Debug)]
pub struct MergeOutcome {
    pub cells: usize,
    pub rows: usize,
    pub files: Vec<PathBuf>,
}

/// A cell found: its file, the file's bytes (to tell a copy from a second
/// computation) and its table rows.
type Found = (PathBuf, Vec<u8>, Vec<Vec<String>>);

/// Most cells named in one error message (the count is always given).
const NAMED: usize = 20;

/// Merges the sweep directories `dirs` into `out` (see the module docs).
/// `log` gets a line per skipped figure.
pub fn merge(dirs: &[PathBuf], out: &Path, log: &mut dyn FnMut(&str)) -> Result<MergeOutcome> {
    if dirs.is_empty() {
        return Err(Error::invalid("merge", "no sweep directory given"));
    }
    let manifest = common_manifest(dirs)?;
    let mut found: BTreeMap<String, Found> = BTreeMap::new();
    let mut problems: Vec<String> = Vec::new();
    for dir in dirs {
        let cells_dir = super::cells_dir(dir);
        let mut names: Vec<String> = match std::fs::read_dir(&cells_dir) {
            Ok(entries) => entries
                .flatten()
                .filter_map(|e| e.file_name().to_str().map(str::to_string))
                .collect(),
            Err(source) => {
                return Err(Error::Io {
                    path: cells_dir,
                    source,
                })
            }
        };
        names.sort();
        for name in names {
            // Temporary files of a running or killed shard are not cells.
            let Some(id) = name.strip_suffix(".json") else {
                continue;
            };
            if name.starts_with('.') || !super::is_cell_id(id) {
                continue;
            }
            let path = cells_dir.join(&name);
            let Some(entry) = manifest.cells.iter().find(|c| c.id == id) else {
                problems.push(format!(
                    "{} is not a cell of this sweep (not in the manifest)",
                    path.display()
                ));
                continue;
            };
            let cell = match read_cell(&path) {
                Ok(c) => c,
                Err(e) => {
                    problems.push(format!("conflicting cell {}: {e}", describe(entry)));
                    continue;
                }
            };
            if cell.canonical != entry.canonical {
                problems.push(format!(
                    "conflicting cell {}: {} was computed for another configuration ({})",
                    describe(entry),
                    path.display(),
                    super::first_difference(&entry.canonical, &cell.canonical)
                ));
                continue;
            }
            let bytes = std::fs::read(&path).map_err(|source| Error::Io {
                path: path.clone(),
                source,
            })?;
            match found.get(id) {
                Some((first, first_bytes, _)) if *first_bytes != bytes => {
                    problems.push(format!(
                        "conflicting cell {}: it is in both {} and {} with different contents \
                         (computed twice); keep one",
                        describe(entry),
                        first.display(),
                        path.display()
                    ));
                }
                Some(_) => {}
                None => {
                    found.insert(id.to_string(), (path, bytes, cell.rows));
                }
            }
        }
    }
    let missing: Vec<&ManifestCell> = manifest
        .cells
        .iter()
        .filter(|c| !found.contains_key(&c.id))
        .collect();
    if !missing.is_empty() {
        let mut s = format!(
            "{} of {} cells are missing (no such cell in {}):",
            missing.len(),
            manifest.cells.len(),
            dirs.iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        for c in missing.iter().take(NAMED) {
            let _ = write!(s, "\n  missing cell {}", describe(c));
        }
        if missing.len() > NAMED {
            let _ = write!(s, "\n  ... and {} more", missing.len() - NAMED);
        }
        problems.insert(0, s);
    }
    if !problems.is_empty() {
        let more = problems.len().saturating_sub(NAMED + 1);
        problems.truncate(NAMED + 1);
        let mut s = problems.join("\n");
        if more > 0 {
            let _ = write!(s, "\n... and {more} more problems");
        }
        return Err(Error::invalid(
            "merge input",
            format!("{s}\nnothing was written"),
        ));
    }

    // Everything is checked; build every output in memory before writing any.
    let mut rows: Vec<&Vec<String>> = Vec::new();
    for c in &manifest.cells {
        rows.extend(found[&c.id].2.iter());
    }
    let csv = table_csv(&rows);
    #[cfg(feature = "plots")]
    let figures = crate::plots::sweep::figures(&rows, log)?;
    #[cfg(not(feature = "plots"))]
    let figures: Vec<(String, String)> = {
        log("no figures: this mpclab was built without the feature `plots`");
        Vec::new()
    };
    std::fs::create_dir_all(out)
        .map_err(|e| Error::invalid("out", format!("{}: cannot create it: {e}", out.display())))?;
    let mut files = Vec::new();
    let csv_path = out.join("sweep.csv");
    crate::report::check_writable_as(&csv_path, "out")?;
    let fig_dir = out.join("figures");
    if !figures.is_empty() {
        std::fs::create_dir_all(&fig_dir).map_err(|e| {
            Error::invalid(
                "out",
                format!("{}: cannot create it: {e}", fig_dir.display()),
            )
        })?;
    }
    crate::report::write_atomic(&csv_path, csv.as_bytes())?;
    files.push(csv_path);
    for (name, svg) in figures {
        let path = fig_dir.join(name);
        crate::report::write_atomic(&path, svg.as_bytes())?;
        files.push(path);
    }
    Ok(MergeOutcome {
        cells: manifest.cells.len(),
        rows: rows.len(),
        files,
    })
}

fn describe(c: &ManifestCell) -> String {
    format!("{} ({})", c.id, c.describe())
}

/// The one manifest all DIRs share.
fn common_manifest(dirs: &[PathBuf]) -> Result<Manifest> {
    let mut first: Option<(PathBuf, Manifest)> = None;
    for dir in dirs {
        let path = super::manifest_path(dir);
        if !path.exists() {
            return Err(Error::invalid(
                "merge input",
                format!(
                    "{} is not a sweep directory: it has no sweep.json (written by `mpclab sweep --out {}`)",
                    dir.display(),
                    dir.display()
                ),
            ));
        }
        let m = super::read_manifest(&path)?;
        match &first {
            None => first = Some((dir.clone(), m)),
            Some((d0, m0)) => {
                if *m0 != m {
                    return Err(Error::invalid(
                        "merge input",
                        format!(
                            "{} and {} hold different sweeps: {}; nothing was written",
                            d0.display(),
                            dir.display(),
                            super::explain_difference(m0, &m, &d0.display().to_string())
                        ),
                    ));
                }
            }
        }
    }
    Ok(first.map(|(_, m)| m).unwrap_or(Manifest {
        format: super::FORMAT,
        cells: Vec::new(),
    }))
}

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The tidy table: the header, then the rows as given.
pub fn table_csv(rows: &[&Vec<String>]) -> String {
    let mut s = COLUMNS.join(",");
    s.push('\n');
    for r in rows {
        let fields: Vec<String> = r.iter().map(|f| csv_field(f)).collect();
        s.push_str(&fields.join(","));
        s.push('\n');
    }
    s
}
