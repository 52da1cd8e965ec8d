//! Tables read from files when compiling: `Blocks.readTable(fileName,
//! tableName)`, the built-in `readTable`.
//!
//! In: a file name and a table name. Out: the table as rows of numbers:
//! with a table name, the matrix of that name in a file of the Modelica
//! Standard Library's text format (a first line `#1`, then `double
//! name(rows, columns)` or `float …` and the rows, `#` comments
//! anywhere); without one, a CSV file (numbers separated by commas,
//! semicolons, tabs or spaces; `#` comment lines and a first line that is
//! not numbers, the column names, skipped). Or why not: the file, the line
//! and what is wrong.
//! Must not: guess a number that is not one, or accept rows of unequal
//! length.

/// Reads table `name` (CSV when empty) from `path`.
pub fn read(path: &str, name: &str) -> Result<Vec<Vec<f64>>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read the table file `{path}`: {e}"))?;
    if name.is_empty() {
        csv(&text).map_err(|e| format!("`{path}`: {e}"))
    } else {
        msl_text(&text, name).map_err(|e| format!("`{path}`: {e}"))
    }
}

fn numbers(line: &str) -> Option<Vec<f64>> {
    line.split(|c: char| c == ',' || c == ';' || c.is_whitespace())
        .filter(|f| !f.is_empty())
        .map(|f| f.parse::<f64>().ok().filter(|x| x.is_finite()))
        .collect()
}

fn csv(text: &str) -> Result<Vec<Vec<f64>>, String> {
    let mut rows: Vec<Vec<f64>> = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        match numbers(line) {
            Some(row) => {
                if let Some(first) = rows.first() {
                    if first.len() != row.len() {
                        return Err(format!(
                            "line {}: {} numbers, where the first row has {}",
                            k + 1,
                            row.len(),
                            first.len()
                        ));
                    }
                }
                rows.push(row);
            }
            // The column names, above the first row.
            None if rows.is_empty() && !line.chars().next().is_some_and(|c| c.is_ascii_digit() || c == '-') => {}
            None => return Err(format!("line {}: not a row of numbers: `{line}`", k + 1)),
        }
    }
    if rows.is_empty() {
        return Err("no rows of numbers".into());
    }
    Ok(rows)
}

/// `double name(3, 2)` (or `float`): the matrix's size.
fn header(line: &str, name: &str) -> Option<(usize, usize)> {
    let rest = line.strip_prefix("double").or_else(|| line.strip_prefix("float"))?;
    let rest = rest.trim_start().strip_prefix(name)?.trim_start();
    let inner = rest.strip_prefix('(')?.split(')').next()?;
    let (r, c) = inner.split_once(',')?;
    Some((r.trim().parse().ok()?, c.trim().parse().ok()?))
}

fn msl_text(text: &str, name: &str) -> Result<Vec<Vec<f64>>, String> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, first)) if first.trim_start().starts_with("#1") => {}
        _ => return Err("not a table file in MSL's text format: its first line must be `#1`".into()),
    }
    let mut size = None;
    for (_, line) in lines.by_ref() {
        if let Some(s) = header(line.trim(), name) {
            size = Some(s);
            break;
        }
    }
    let Some((rows, columns)) = size else {
        return Err(format!("no table `{name}` (a line `double {name}(rows, columns)`)"));
    };
    let mut values = Vec::with_capacity(rows * columns);
    let mut last = 0;
    for (k, line) in lines {
        if values.len() == rows * columns {
            break;
        }
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        last = k + 1;
        let row = numbers(line).ok_or_else(|| format!("line {}: not a row of numbers: `{line}`", k + 1))?;
        values.extend(row);
    }
    if values.len() != rows * columns {
        return Err(format!(
            "table `{name}` declares {rows}×{columns} numbers, the file has {} (to line {last})",
            values.len()
        ));
    }
    Ok(values.chunks(columns).map(<[f64]>::to_vec).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_rows_with_a_header_and_comments() {
        let t = csv("# road profile\ntime, z\n0, 0\n1.5; -0.25\n2\t1e-3\n").expect("reads");
        assert_eq!(t, vec![vec![0.0, 0.0], vec![1.5, -0.25], vec![2.0, 1e-3]]);
        assert!(csv("0, 1\n1, 2, 3\n").expect_err("ragged").contains("line 2"));
        assert!(csv("0, 1\n1, x\n").expect_err("not numbers").contains("line 2"));
    }

    #[test]
    fn msl_text_format_finds_the_named_table() {
        let text = "#1\n# comment\ndouble other(1,2)\n9 9\ndouble tab1(3, 2) # the one\n0 0\n1 1 # one\n2 4\n";
        assert_eq!(msl_text(text, "tab1").expect("reads"), vec![vec![0.0, 0.0], vec![1.0, 1.0], vec![2.0, 4.0]]);
        assert!(msl_text(text, "none").expect_err("absent").contains("no table `none`"));
        assert!(msl_text("double t(1,1)\n1\n", "t").expect_err("no #1").contains("#1"));
        assert!(msl_text("#1\ndouble t(2,2)\n1 2\n", "t").expect_err("short").contains("2×2"));
    }
}
