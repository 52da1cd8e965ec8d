//! A sweep's results: one row per grid point, and the table as CSV and
//! JSON.
//!
//! In: the rows of the runs. Out: [`Table`] with its CSV and JSON forms.
//! Must not: run anything.

/// The outcome of one run: its parameter values, its metrics (NaN when the
/// run failed) and the error when it failed.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub parameters: Vec<f64>,
    pub metrics: Vec<f64>,
    pub error: Option<String>,
    /// The run's warnings (`W0502: …`): its metrics may be inaccurate.
    pub warnings: Vec<String>,
}

/// The result of a sweep: the parameters' names, the metrics' texts and
/// one row per grid point, in grid order.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    pub parameters: Vec<String>,
    pub metrics: Vec<String>,
    pub rows: Vec<Row>,
    /// The grid index of the first row: 0, unless the table holds one
    /// slice of the grid ([`super::Sweep::run_range`]).
    pub first: usize,
    /// How many runs the table was to hold (the grid's, or the slice's):
    /// more than `rows` if the sweep was cancelled (its experiment's
    /// token), which keeps the runs that had finished.
    pub runs: usize,
}

impl Table {
    /// Did every run of the grid finish (not cancelled)?
    pub fn is_complete(&self) -> bool {
        self.rows.len() == self.runs
    }

    /// How many runs failed.
    pub fn failures(&self) -> usize {
        self.rows.iter().filter(|r| r.error.is_some()).count()
    }

    /// CSV: a header `<parameters>,<metrics>,error`, one row per run
    /// (fields with commas or quotes quoted; NaN for a failed run's
    /// metrics, the error text in the last column, empty when it succeeded).
    pub fn to_csv(&self) -> String {
        let mut out = String::new();
        let header: Vec<String> =
            self.parameters.iter().chain(&self.metrics).map(|s| csv_field(s)).chain(["error".to_string()]).collect();
        out.push_str(&header.join(","));
        out.push('\n');
        for r in &self.rows {
            let mut fields: Vec<String> =
                r.parameters.iter().chain(&r.metrics).map(|x| crate::simulate::shortest(*x)).collect();
            fields.push(r.error.as_deref().map(csv_field).unwrap_or_default());
            out.push_str(&fields.join(","));
            out.push('\n');
        }
        out
    }

    /// JSON: `{"model", "parameters": [names], "metrics": [texts], "rows":
    /// [{"parameters": [values], "metrics": [values or null], "error":
    /// null or text}]}`.
    pub fn to_json(&self, model: &str) -> serde_json::Value {
        serde_json::to_value(self.view(model)).unwrap_or_default()
    }

    /// The table as a typed view (what [`Table::to_json`] serializes): keys
    /// in the documented order, numbers that are not finite as `null`.
    pub fn view<'a>(&'a self, model: &'a str) -> TableView<'a> {
        TableView {
            model,
            parameters: &self.parameters,
            metrics: &self.metrics,
            rows: self
                .rows
                .iter()
                .map(|r| RowView {
                    parameters: finite(&r.parameters),
                    metrics: finite(&r.metrics),
                    error: r.error.as_deref(),
                })
                .collect(),
        }
    }
}

/// The JSON of a sweep's [`Table`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct TableView<'a> {
    pub model: &'a str,
    /// The swept parameters' names.
    pub parameters: &'a [String],
    /// The metrics, as written.
    pub metrics: &'a [String],
    pub rows: Vec<RowView<'a>>,
}

/// One run of a [`TableView`]: `null` for a number that is not finite.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RowView<'a> {
    pub parameters: Vec<Option<f64>>,
    pub metrics: Vec<Option<f64>>,
    /// `CODE: message` of a failed run.
    pub error: Option<&'a str>,
}

/// Numbers for JSON: those that are not finite as `None` (`null`).
pub(super) fn finite(xs: &[f64]) -> Vec<Option<f64>> {
    xs.iter().map(|x| x.is_finite().then_some(*x)).collect()
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
