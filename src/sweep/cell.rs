//! Running one shard of a sweep: the manifest checked or written, complete
//! cells skipped, each remaining cell run as `bench` runs a case and written
//! to `DIR/cells/<id>.json` atomically (a temporary `.<id>.*.tmp` in the same
//! directory, renamed when complete), so an interrupted shard leaves only
//! complete cells and temporary files, which the next start of the same
//! shard removes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::progress::Progress;
use super::{Cell, Manifest, ManifestCell, Shard, Sweep, FORMAT};
use crate::error::{Error, Result};
use crate::report::{Report, Violations};
use crate::sink::NullSink;

/// The columns of the tidy table, in order. Every column whose value is a
/// measured time (machine-dependent) has `time` in its name; every other
/// column is a function of the cell's configuration alone.
pub const COLUMNS: [&str; 32] = [
    "cell_id",
    "plant",
    "plant_f0",
    "sigma",
    "a",
    "c",
    "horizon",
    "u_min",
    "u_max",
    "steps",
    "runs",
    "seed",
    "controller",
    "x0_index",
    "x0",
    "mean_cost",
    "stderr",
    "u0",
    "gap_to_opt_pct",
    "gap_to_opt_stderr_pct",
    "fallbacks",
    "halved_steps",
    "out_of_range",
    "bound_active_share",
    "constraints",
    "violation_freq",
    "violation_ci95_lo",
    "violation_ci95_hi",
    "step_time_median_us",
    "step_time_p90_us",
    "relative_time",
    "cell_wall_time_s",
];

/// A cell file, `DIR/cells/<id>.json`: the canonical configuration it was
/// computed for, its rows of the tidy table (numbers as Rust's shortest
/// round-trip text, so merging reproduces them exactly), and bench's full
/// report of the case.
#[derive(Debug, Serialize)]
struct CellFileOut<'a> {
    format: u32,
    id: &'a str,
    canonical: &'a str,
    columns: Vec<&'static str>,
    rows: Vec<Vec<String>>,
    report: &'a Report,
}

/// What `merge` and resume read back from a cell file.
#[derive(Debug, Deserialize)]
pub struct CellFile {
    pub format: u32,
    pub id: String,
    pub canonical: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

/// The table rows of one finished cell: one per controller x x0.
pub fn rows(cell: &Cell, report: &Report, wall_time_s: f64) -> Vec<Vec<String>> {
    let num = |x: f64| format!("{x}");
    let opt = |x: Option<f64>| x.map_or(String::new(), num);
    // A vector in one column: its entries separated by spaces.
    let vec = |v: &[f64]| v.iter().map(|&x| num(x)).collect::<Vec<_>>().join(" ");
    let mut out = Vec::new();
    let (u_min, u_max) = match &report.bounds {
        Some(b) => (vec(b.lo()), vec(b.hi())),
        None => (String::new(), String::new()),
    };
    for c in &report.controllers {
        // One number per constraint, space-separated (empty without any).
        let per_constraint = |f: &dyn Fn(&Violations) -> f64| {
            c.violations
                .iter()
                .flatten()
                .map(|v| num(f(v)))
                .collect::<Vec<_>>()
                .join(" ")
        };
        for (i, x0) in report.x0.iter().enumerate() {
            out.push(vec![
                cell.id.clone(),
                report.plant.clone(),
                report.plant_f0.clone(),
                vec(report.sigma.std()),
                opt(report.a),
                opt(report.c),
                report.horizon.to_string(),
                u_min.clone(),
                u_max.clone(),
                report.steps.to_string(),
                report.runs.to_string(),
                report.seed.to_string(),
                c.name.to_string(),
                i.to_string(),
                vec(x0),
                num(c.mean_cost[i]),
                num(c.stderr[i]),
                vec(&c.u0[i]),
                opt(c.gap_to_opt_pct.as_ref().map(|g| g[i])),
                opt(c.gap_to_opt_stderr_pct.as_ref().map(|g| g[i])),
                c.fallbacks.to_string(),
                c.halved_steps.to_string(),
                c.out_of_range.to_string(),
                opt(c.bound_active_share.as_ref().map(|v| v[i])),
                report
                    .constraints
                    .as_ref()
                    .map_or(String::new(), |cs| cs.names().join(" ")),
                per_constraint(&|v: &Violations| v.frequency[i]),
                per_constraint(&|v: &Violations| v.ci95[i][0]),
                per_constraint(&|v: &Violations| v.ci95[i][1]),
                opt(c.step_time_s.map(|t| t.median * 1e6)),
                opt(c.step_time_s.map(|t| t.p90 * 1e6)),
                opt(c.relative_time),
                num(wall_time_s),
            ]);
        }
    }
    out
}

/// `DIR/cells/<id>.json`.
pub fn cell_path(dir: &Path, id: &str) -> PathBuf {
    super::cells_dir(dir).join(format!("{id}.json"))
}

/// Reads a cell file and checks it against its name: its id, its canonical
/// configuration hashing to that id, the format and the columns.
pub fn read_cell(path: &Path) -> Result<CellFile> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |why: String| Error::invalid("cell file", format!("{}: {why}", path.display()));
    let cell: CellFile =
        serde_json::from_str(&text).map_err(|e| bad(format!("not a sweep cell: {e}")))?;
    if cell.format != FORMAT {
        return Err(bad(format!(
            "format {}, this mpclab writes {FORMAT}",
            cell.format
        )));
    }
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    if cell.id != stem || super::cell_id(&cell.canonical) != cell.id {
        return Err(bad(format!(
            "its contents do not match its id {stem} (the file was edited or renamed)"
        )));
    }
    if cell.columns != COLUMNS {
        return Err(bad("its columns are not this mpclab's".to_string()));
    }
    if cell.rows.iter().any(|r| r.len() != COLUMNS.len()) {
        return Err(bad("a row has the wrong number of fields".to_string()));
    }
    Ok(cell)
}

/// The sweep directory made ready for a shard: created if missing, checked
/// writable, the manifest written if absent and otherwise compared.
pub fn prepare_dir(dir: &Path, manifest: &Manifest) -> Result<()> {
    let cells = super::cells_dir(dir);
    std::fs::create_dir_all(&cells).map_err(|e| {
        Error::invalid(
            "out",
            format!(
                "{}: cannot create the sweep directory: {e}",
                cells.display()
            ),
        )
    })?;
    tempfile::NamedTempFile::new_in(&cells)
        .map(drop)
        .map_err(|e| {
            Error::invalid(
                "out",
                format!("{}: cannot write there: {e}", cells.display()),
            )
        })?;
    let path = super::manifest_path(dir);
    if !path.exists() {
        let json = serde_json::to_string_pretty(manifest)
            .map_err(|e| Error::Numerical(format!("cannot encode the manifest: {e}")))?;
        // Shards starting at once write the same bytes; the rename is atomic.
        crate::report::write_atomic(&path, format!("{json}\n").as_bytes())?;
    }
    let existing = super::read_manifest(&path)?;
    if existing.ids() != manifest.ids() {
        return Err(Error::invalid(
            "out",
            format!(
                "{} holds a different sweep ({} cells; this command has {}): {}. \
                 Use another --out for another sweep",
                dir.display(),
                existing.cells.len(),
                manifest.cells.len(),
                super::explain_difference(&existing, manifest, "that directory")
            ),
        ));
    }
    Ok(())
}

/// Removes the temporary files an interrupted run of this shard may have
/// left (only this shard's: other shards may be writing theirs right now).
fn remove_stale_temporaries(dir: &Path, shard: Shard) -> Result<usize> {
    let cells = super::cells_dir(dir);
    let mut removed = 0;
    let entries = std::fs::read_dir(&cells).map_err(|source| Error::Io {
        path: cells.clone(),
        source,
    })?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(rest) = name.strip_prefix('.') else {
            continue;
        };
        if !name.ends_with(".tmp") {
            continue;
        }
        let id = rest.split('.').next().unwrap_or("");
        if super::is_cell_id(id) && shard.contains(id) && std::fs::remove_file(entry.path()).is_ok()
        {
            removed += 1;
        }
    }
    Ok(removed)
}

/// What a shard did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShardOutcome {
    /// Cells of the shard.
    pub in_shard: usize,
    /// Cells already complete, skipped.
    pub skipped: usize,
    /// Cells computed now.
    pub computed: usize,
    /// Cells that failed, with the reason.
    pub failed: Vec<(String, String)>,
}

impl ShardOutcome {
    /// The error naming every failed cell, if any failed.
    pub fn failure(&self, sweep: &Sweep, shard: Shard) -> Option<Error> {
        if self.failed.is_empty() {
            return None;
        }
        let manifest = sweep.manifest();
        let list: Vec<String> = self
            .failed
            .iter()
            .map(|(id, e)| format!("  cell {}: {e}", describe_id(&manifest, id)))
            .collect();
        Some(Error::Numerical(format!(
            "{} of {} cells of shard {shard} failed (the others are written; run the same \
             command again to retry them):\n{}",
            self.failed.len(),
            self.in_shard,
            list.join("\n")
        )))
    }
}

/// Runs this shard's share of the sweep into `dir`. A cell that fails (a
/// non-finite state in a run) does not stop the others; it is reported in
/// the outcome, and the command exits non-zero.
pub fn run_shard(
    sweep: &Sweep,
    dir: &Path,
    shard: Shard,
    progress: &mut Progress,
) -> Result<ShardOutcome> {
    let manifest = sweep.manifest();
    prepare_dir(dir, &manifest)?;
    let removed = remove_stale_temporaries(dir, shard)?;
    if removed > 0 {
        progress.log(&format!(
            "removed {removed} temporary file(s) an interrupted run left in {}",
            super::cells_dir(dir).display()
        ));
    }
    let mine: Vec<&Cell> = sweep
        .cells
        .iter()
        .filter(|c| shard.contains(&c.id))
        .collect();
    let mut todo = Vec::new();
    let mut skipped = 0;
    for cell in &mine {
        let path = cell_path(dir, &cell.id);
        if !path.exists() {
            todo.push(*cell);
            continue;
        }
        let existing = read_cell(&path)?;
        if existing.canonical != cell.canonical {
            return Err(Error::invalid(
                "out",
                format!(
                    "{} holds cell {} with a different configuration ({}); remove it or use \
                     another --out",
                    path.display(),
                    cell.id,
                    super::first_difference(&existing.canonical, &cell.canonical)
                ),
            ));
        }
        skipped += 1;
    }
    let mut outcome = ShardOutcome {
        in_shard: mine.len(),
        skipped,
        computed: 0,
        failed: Vec::new(),
    };
    if mine.is_empty() {
        progress.log(&format!(
            "shard {shard}: no cells (the {} cell ids all hash to other shards); nothing to do",
            sweep.cells.len()
        ));
        return Ok(outcome);
    }
    progress.log(&format!(
        "shard {shard}: {} of {} cells, {} already complete, {} to run",
        mine.len(),
        sweep.cells.len(),
        skipped,
        todo.len()
    ));
    progress.start(&todo);
    for (k, cell) in todo.iter().enumerate() {
        let t0 = Instant::now();
        let result = run_cell(cell, dir, &mut |done, total| progress.items(k, done, total));
        let secs = t0.elapsed().as_secs_f64();
        match result {
            Ok(()) => {
                outcome.computed += 1;
                progress.cell_finished(k, cell, secs, None);
            }
            Err(e) => {
                progress.cell_finished(k, cell, secs, Some(&e.to_string()));
                outcome.failed.push((cell.id.clone(), e.to_string()));
            }
        }
    }
    progress.finish();
    Ok(outcome)
}

/// Runs one cell as `bench` runs the same case and writes its file.
pub fn run_cell(cell: &Cell, dir: &Path, progress: &mut dyn FnMut(usize, usize)) -> Result<()> {
    let t0 = Instant::now();
    let (report, _) = crate::bench::run_case(&cell.config, &mut NullSink, progress)?;
    report.check_finite()?;
    let wall = t0.elapsed().as_secs_f64();
    let file = CellFileOut {
        format: FORMAT,
        id: &cell.id,
        canonical: &cell.canonical,
        columns: COLUMNS.to_vec(),
        rows: rows(cell, &report, wall),
        report: &report,
    };
    let json = serde_json::to_string_pretty(&file)
        .map_err(|e| Error::Numerical(format!("cannot encode cell {}: {e}", cell.id)))?;
    crate::report::write_atomic_prefixed(
        &cell_path(dir, &cell.id),
        format!("{json}\n").as_bytes(),
        &format!(".{}.", cell.id),
        ".tmp",
    )
}

/// The manifest cell of a cell id, for messages.
pub fn describe_id(manifest: &Manifest, id: &str) -> String {
    manifest.cells.iter().find(|c| c.id == id).map_or_else(
        || id.to_string(),
        |c: &ManifestCell| format!("{id} ({})", c.describe()),
    )
}
