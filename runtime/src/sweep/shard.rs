//! Slices of a sweep for job arrays (`vibc sweep --shard K/N`), and the
//! whole table joined again from them (`vibc sweep --merge`).
//!
//! In: a checked [`Sweep`] and a [`Shard`]; for a merge, the slices'
//! [`ShardFile`]s. Out: the slice's file (its table, with a
//! [`Fingerprint`] of the model and of the grid), and the merged
//! [`Table`], rows in grid order, exactly the rows the slices computed.
//! Must not: run anything when merging, or merge slices that could come
//! from different sweeps (another model, vibc, grid, metric or
//! experiment): their fingerprints must agree.
//!
//! Slice K of N holds the grid points `⌊(K−1)·R/N⌋ .. ⌊K·R/N⌋` of the
//! grid's R points: contiguous, in grid order, sizes differing by at most
//! one.

use super::{Row, Sweep, Table};
use crate::error::{Error, SweepError};
use sha2::{Digest, Sha256};
use std::ops::Range;

/// One slice of a grid: `index` of `count` (1-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// Parses `K/N` with 1 ≤ K ≤ N.
    pub fn parse(text: &str) -> Result<Shard, Error> {
        let bad = |why: &str| Error::from(SweepError::Shard { why: format!("--shard `{text}`: {why}") });
        let (k, n) = text.split_once('/').ok_or_else(|| bad("write K/N, e.g. `3/8` for the third of eight slices"))?;
        let whole = |s: &str| s.trim().parse::<usize>().ok().filter(|x| *x >= 1);
        let (Some(index), Some(count)) = (whole(k), whole(n)) else {
            return Err(bad("K and N are whole numbers of at least 1"));
        };
        if index > count {
            return Err(bad(&format!("the slice {index} is past the last, {count}")));
        }
        Ok(Shard { index, count })
    }

    /// The grid points of this slice, of a grid of `runs` points.
    pub fn range(&self, runs: usize) -> Range<usize> {
        let at = |k: usize| ((runs as u128 * k as u128) / self.count as u128) as usize;
        at(self.index - 1)..at(self.index)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What a sweep's rows depend on, as SHA-256 hashes (hexadecimal):
/// `model`, the compiled model and the vibc that runs it; `grid`, the grid
/// (names and values), the metrics and the experiment every run starts
/// from (times, solver options, parameter and start values set).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Fingerprint {
    pub model: String,
    pub grid: String,
}

impl Fingerprint {
    pub fn of(sweep: &Sweep<'_>) -> Fingerprint {
        let mut model = Sha256::new();
        model.update(env!("CARGO_PKG_VERSION").as_bytes());
        model.update([0]);
        model.update(sweep.compiled().to_json().as_bytes());
        let mut grid = Sha256::new();
        for p in &sweep.grid().parameters {
            grid.update(p.name.as_bytes());
            grid.update([0]);
            for x in &p.values {
                grid.update(x.to_bits().to_le_bytes());
            }
            grid.update([1]);
        }
        for m in sweep.metrics() {
            grid.update(m.to_string().as_bytes());
            grid.update([0]);
        }
        let e = sweep.experiment();
        // Debug prints every f64 so that it reads back to the same bits.
        let base = format!(
            "{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{}|{}|{}",
            e.start,
            e.stop,
            e.interval,
            e.solver,
            e.parameters,
            e.starts,
            e.variables,
            e.every_step,
            e.strict_bounds,
            e.event_rows
        );
        grid.update(base.as_bytes());
        let hex = |h: Sha256| h.finalize().iter().map(|b| format!("{b:02x}")).collect();
        Fingerprint { model: hex(model), grid: hex(grid) }
    }
}

/// The file of one slice (JSON): what [`merge`] needs to check and join.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ShardFile {
    /// The model's class name.
    pub model: String,
    /// The vibc that ran it.
    pub vibc: String,
    pub shard: ShardInfo,
    /// The swept parameters' names.
    pub parameters: Vec<String>,
    /// The metrics, as written.
    pub metrics: Vec<String>,
    pub rows: Vec<ShardRow>,
}

/// Which slice a [`ShardFile`] holds, of which sweep.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ShardInfo {
    pub index: usize,
    pub count: usize,
    /// The grid index of its first row.
    pub first: usize,
    /// How many runs the slice has (its rows, unless it was interrupted).
    pub runs: usize,
    /// How many runs the whole grid has.
    pub grid_runs: usize,
    pub fingerprint: Fingerprint,
}

/// One run of a [`ShardFile`]: numbers that are not finite as `null`
/// (read back as NaN).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ShardRow {
    pub parameters: Vec<Option<f64>>,
    pub metrics: Vec<Option<f64>>,
    pub error: Option<String>,
    #[serde(default)]
    pub warnings: Vec<String>,
}

impl ShardFile {
    /// The file of slice `shard` of `sweep`, whose rows are `table`
    /// (from [`Sweep::run_range`] of the slice's range).
    pub fn new(sweep: &Sweep<'_>, shard: Shard, table: &Table) -> ShardFile {
        use super::table::finite;
        ShardFile {
            model: sweep.compiled().model.name.clone(),
            vibc: env!("CARGO_PKG_VERSION").to_string(),
            shard: ShardInfo {
                index: shard.index,
                count: shard.count,
                first: table.first,
                runs: table.runs,
                grid_runs: sweep.grid().len(),
                fingerprint: Fingerprint::of(sweep),
            },
            parameters: table.parameters.clone(),
            metrics: table.metrics.clone(),
            rows: table
                .rows
                .iter()
                .map(|r| ShardRow {
                    parameters: finite(&r.parameters),
                    metrics: finite(&r.metrics),
                    error: r.error.clone(),
                    warnings: r.warnings.clone(),
                })
                .collect(),
        }
    }

    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).unwrap_or_default();
        s.push('\n');
        s
    }

    /// Reads a slice's file; why not, if it is not one.
    pub fn from_json(text: &str) -> Result<ShardFile, String> {
        serde_json::from_str(text).map_err(|e| format!("not a slice of a vibc sweep (`vibc sweep --shard`): {e}"))
    }
}

/// Joins the `N` slices of one sweep, given as `(name, file)` (the name,
/// a path, says which file an error is about), in any order: the model's
/// name and the whole table, rows in grid order. Refuses slices of
/// different sweeps (model or grid fingerprints, or N, differ), a slice
/// twice, a slice missing, and a slice that is incomplete (interrupted).
pub fn merge(files: Vec<(String, ShardFile)>) -> Result<(String, Table), Error> {
    let bad = |why: String| Error::from(SweepError::Shard { why });
    let Some((first_name, first)) = files.first() else {
        return Err(bad("--merge needs the slices' files".into()));
    };
    let count = first.shard.count;
    let mut slots: Vec<Option<&(String, ShardFile)>> = vec![None; count];
    for f @ (name, file) in &files {
        let s = &file.shard;
        if s.fingerprint.model != first.shard.fingerprint.model {
            return Err(bad(format!(
                "`{name}` is a slice of a sweep of another model (or another vibc) than `{first_name}`: their model fingerprints differ"
            )));
        }
        if s.fingerprint.grid != first.shard.fingerprint.grid
            || s.count != count
            || s.grid_runs != first.shard.grid_runs
        {
            return Err(bad(format!(
                "`{name}` is a slice of another grid than `{first_name}` (the parameters' values, the metrics, the experiment (times, tolerances, values set at run time) or the number of slices differ)"
            )));
        }
        let shard = Shard { index: s.index, count };
        if s.index == 0 || s.index > count || shard.range(s.grid_runs) != (s.first..s.first + s.runs) {
            return Err(bad(format!("`{name}` is not a well-formed slice {}/{count}", s.index)));
        }
        if file.rows.len() != s.runs {
            return Err(bad(format!(
                "`{name}` (slice {}) is incomplete: {} of its {} runs finished (it was interrupted); run that slice again",
                s.index,
                file.rows.len(),
                s.runs
            )));
        }
        match &mut slots[s.index - 1] {
            Some((other, _)) => {
                return Err(bad(format!("slice {}/{count} is given twice: `{other}` and `{name}`", s.index)));
            }
            slot => *slot = Some(f),
        }
    }
    let missing: Vec<String> =
        slots.iter().enumerate().filter(|(_, s)| s.is_none()).map(|(k, _)| format!("{}/{count}", k + 1)).collect();
    if !missing.is_empty() {
        return Err(bad(format!(
            "the slice{} {} {} missing",
            plural(missing.len()),
            missing.join(", "),
            is_are(missing.len())
        )));
    }
    let nan = |xs: &[Option<f64>]| xs.iter().map(|x| x.unwrap_or(f64::NAN)).collect();
    let rows: Vec<Row> = slots
        .iter()
        .flatten()
        .flat_map(|(_, f)| &f.rows)
        .map(|r| Row {
            parameters: nan(&r.parameters),
            metrics: nan(&r.metrics),
            error: r.error.clone(),
            warnings: r.warnings.clone(),
        })
        .collect();
    let table = Table {
        parameters: first.parameters.clone(),
        metrics: first.metrics.clone(),
        runs: rows.len(),
        first: 0,
        rows,
    };
    Ok((first.model.clone(), table))
}

fn plural(n: usize) -> &'static str {
    if n == 1 {
        ""
    } else {
        "s"
    }
}

fn is_are(n: usize) -> &'static str {
    if n == 1 {
        "is"
    } else {
        "are"
    }
}
