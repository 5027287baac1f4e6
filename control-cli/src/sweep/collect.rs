//! `sweep collect`: the points' summaries as one CSV, and their seeds averaged into another.

use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::*;

/// One point as collected.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub index: usize,
    pub name: String,
    pub params: Vec<(String, String)>,
    pub seed: u64,
    /// done, stopped_early, refused, failed, pending
    pub status: String,
    pub message: String,
    pub v1: Option<f64>,
    pub v1_err: Option<f64>,
    pub v2: Option<f64>,
    pub v2_err: Option<f64>,
    pub v1_minus_v2: Option<f64>,
    pub v1_minus_v2_err: Option<f64>,
    pub v1_lagrangian: Option<f64>,
    pub v2_lagrangian: Option<f64>,
    pub energy: Option<f64>,
    pub energy_err: Option<f64>,
    pub drive_strength: Option<f64>,
    pub cycles: Option<u64>,
    pub steps: Option<u64>,
    pub steps_per_cycle: u64,
    pub wall_seconds: Option<f64>,
    pub particle_steps_per_second: Option<f64>,
}

pub(super) fn num(v: &serde_json::Value, path: &[&str]) -> Option<f64> {
    path.iter()
        .try_fold(v, |v, k| v.get(k))
        .and_then(|v| v.as_f64())
}

/// Reads every point folder (one with point.json) of a sweep folder, in sweep order.
pub fn collect(dir: &Path) -> Result<Vec<Row>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    let mut rows = vec![];
    for entry in entries {
        let path = entry?.path();
        let point_file = path.join(POINT);
        if !point_file.exists() {
            continue;
        }
        let rec: PointRecord = serde_json::from_str(&std::fs::read_to_string(&point_file)?)
            .with_context(|| format!("{} does not parse", point_file.display()))?;
        let mut row = Row {
            index: rec.point.index,
            name: rec.point.name.clone(),
            params: rec.point.params.clone(),
            seed: rec.point.seed,
            status: "pending".into(),
            message: String::new(),
            v1: None,
            v1_err: None,
            v2: None,
            v2_err: None,
            v1_minus_v2: None,
            v1_minus_v2_err: None,
            v1_lagrangian: None,
            v2_lagrangian: None,
            energy: None,
            energy_err: None,
            drive_strength: None,
            cycles: None,
            steps: None,
            steps_per_cycle: rec.steps_per_cycle,
            wall_seconds: None,
            particle_steps_per_second: None,
        };
        if let Some(from) = rec.raised_from {
            row.message = format!("steps per cycle raised from {from}");
        }
        let summary = path.join(SUMMARY);
        if summary.exists() {
            let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary)?)
                .with_context(|| format!("{} does not parse", summary.display()))?;
            row.v1 = num(&s, &["v1_mm_s"]);
            row.v1_err = num(&s, &["v1_stderr_mm_s"]);
            row.v2 = num(&s, &["v2_mm_s"]);
            row.v2_err = num(&s, &["v2_stderr_mm_s"]);
            row.v1_minus_v2 = num(&s, &["analysis", "v1_minus_v2_mm_s"]);
            row.v1_minus_v2_err = num(&s, &["analysis", "v1_minus_v2_stderr_mm_s"]);
            row.v1_lagrangian = num(&s, &["analysis", "v1_lagrangian_mm_s"]);
            row.v2_lagrangian = num(&s, &["analysis", "v2_lagrangian_mm_s"]);
            row.energy = num(&s, &["kinetic_energy_mean"]);
            row.energy_err = num(&s, &["kinetic_energy_stderr"]);
            row.drive_strength = num(&s, &["analysis", "drive_strength"]);
            row.cycles = s.get("cycles_measured").and_then(|v| v.as_u64());
            row.steps = s.get("steps").and_then(|v| v.as_u64());
            row.wall_seconds = num(&s, &["wall_seconds"]);
            row.particle_steps_per_second = num(&s, &["particle_steps_per_second"]);
            match s.get("stopped_early").and_then(|v| v.as_str()) {
                Some(e) => {
                    row.status = "stopped_early".into();
                    row.message = e.to_string();
                }
                None => row.status = "done".into(),
            }
        } else if path.join(REFUSED).exists() {
            let r: Refusal = serde_json::from_str(&std::fs::read_to_string(path.join(REFUSED))?)?;
            row.status = "refused".into();
            row.message = r.reason;
        } else if path.join(FAILED).exists() {
            row.status = "failed".into();
            row.message = std::fs::read_to_string(path.join(FAILED))?
                .trim()
                .to_string();
        }
        rows.push(row);
    }
    rows.sort_by_key(|r| r.index);
    Ok(rows)
}

pub(super) fn opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v}")).unwrap_or_default()
}

pub(super) fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The varied keys, in the order of the first row's parameters (every row has the same).
fn param_keys(params: Option<&[(String, String)]>) -> Vec<String> {
    params
        .map(|p| p.iter().map(|(k, _)| k.clone()).collect())
        .unwrap_or_default()
}

/// points.csv: one row per point.
pub fn points_csv(rows: &[Row]) -> String {
    let keys = param_keys(rows.first().map(|r| r.params.as_slice()));
    let mut t = String::new();
    for k in &keys {
        let _ = write!(t, "{k},");
    }
    t.push_str(
        "seed,point,status,v1_mm_s,v1_stderr_mm_s,v2_mm_s,v2_stderr_mm_s,\
         v1_minus_v2_mm_s,v1_minus_v2_stderr_mm_s,v1_lagrangian_mm_s,v2_lagrangian_mm_s,\
         kinetic_energy_mean,kinetic_energy_stderr,drive_strength,cycles_measured,steps,\
         steps_per_cycle,wall_seconds,particle_steps_per_second,message\n",
    );
    for r in rows {
        for (_, v) in &r.params {
            let _ = write!(t, "{},", csv_text(v));
        }
        let _ = writeln!(
            t,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.seed,
            csv_text(&r.name),
            r.status,
            opt(r.v1),
            opt(r.v1_err),
            opt(r.v2),
            opt(r.v2_err),
            opt(r.v1_minus_v2),
            opt(r.v1_minus_v2_err),
            opt(r.v1_lagrangian),
            opt(r.v2_lagrangian),
            opt(r.energy),
            opt(r.energy_err),
            opt(r.drive_strength),
            r.cycles.map(|c| c.to_string()).unwrap_or_default(),
            r.steps.map(|c| c.to_string()).unwrap_or_default(),
            r.steps_per_cycle,
            opt(r.wall_seconds),
            opt(r.particle_steps_per_second),
            csv_text(&r.message)
        );
    }
    t
}

/// A mean over seeds and its error bar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedMean {
    pub mean: f64,
    pub error: Option<f64>,
    pub seeds: usize,
}

/// Combines per-seed means m_i with standard errors s_i (n seeds, equal weights: every seed
/// ran the same cycles). Mean: Σ m_i / n. Error bar: the larger of the propagated error
/// sqrt(Σ s_i²) / n and the scatter between seeds sd(m_i) / sqrt(n) (n ≥ 2): per-cycle
/// blocks are correlated through the bed's period doubling, and seeds are independent, so
/// the between-seed scatter catches what the blocks miss; when it is smaller, the blocks'
/// error is kept.
pub fn combine_seeds(values: &[(f64, Option<f64>)]) -> Option<SeedMean> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mean = values.iter().map(|v| v.0).sum::<f64>() / n as f64;
    let propagated = values
        .iter()
        .map(|v| v.1.map(|s| s * s))
        .sum::<Option<f64>>()
        .map(|s| s.sqrt() / n as f64);
    let between = (n >= 2).then(|| {
        let var = values.iter().map(|v| (v.0 - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        (var / n as f64).sqrt()
    });
    let error = match (propagated, between) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    };
    Some(SeedMean {
        mean,
        error,
        seeds: n,
    })
}

/// One parameter set, seeds combined.
#[derive(Debug, Clone, PartialEq)]
pub struct AveragedRow {
    pub params: Vec<(String, String)>,
    pub points: usize,
    pub done: usize,
    pub v1: Option<SeedMean>,
    pub v2: Option<SeedMean>,
    pub v1_minus_v2: Option<SeedMean>,
    pub energy: Option<SeedMean>,
    pub cycles: u64,
    pub wall_seconds: f64,
    pub steps_per_cycle: u64,
    pub not_done: Vec<String>,
}

impl AveragedRow {
    /// The value of a varied key, as a number.
    pub fn param(&self, key: &str) -> Option<f64> {
        self.params
            .iter()
            .find(|(k, _)| k == key)
            .and_then(|(_, v)| v.parse().ok())
    }
}

pub fn average_over_seeds(rows: &[Row]) -> Vec<AveragedRow> {
    let mut groups: BTreeMap<usize, Vec<&Row>> = BTreeMap::new();
    let mut first_index: BTreeMap<Vec<(String, String)>, usize> = BTreeMap::new();
    for r in rows {
        let k = *first_index.entry(r.params.clone()).or_insert(r.index);
        groups.entry(k).or_default().push(r);
    }
    groups
        .into_values()
        .map(|g| {
            let done: Vec<&&Row> = g.iter().filter(|r| r.status == "done").collect();
            let pick = |f: fn(&Row) -> (Option<f64>, Option<f64>)| {
                let vals: Vec<(f64, Option<f64>)> = done
                    .iter()
                    .filter_map(|r| {
                        let (m, e) = f(r);
                        m.map(|m| (m, e))
                    })
                    .collect();
                combine_seeds(&vals)
            };
            AveragedRow {
                params: g[0].params.clone(),
                points: g.len(),
                done: done.len(),
                v1: pick(|r| (r.v1, r.v1_err)),
                v2: pick(|r| (r.v2, r.v2_err)),
                v1_minus_v2: pick(|r| (r.v1_minus_v2, r.v1_minus_v2_err)),
                energy: pick(|r| (r.energy, r.energy_err)),
                cycles: done.iter().filter_map(|r| r.cycles).sum(),
                wall_seconds: done.iter().filter_map(|r| r.wall_seconds).sum::<f64>() + 0.0,
                steps_per_cycle: g.iter().map(|r| r.steps_per_cycle).max().unwrap_or(0),
                not_done: g
                    .iter()
                    .filter(|r| r.status != "done")
                    .map(|r| format!("{}: {}", r.name, r.status))
                    .collect(),
            }
        })
        .collect()
}

/// averaged.csv: one row per parameter set.
pub fn averaged_csv(rows: &[AveragedRow]) -> String {
    let keys = param_keys(rows.first().map(|r| r.params.as_slice()));
    let mut t = String::new();
    for k in &keys {
        let _ = write!(t, "{k},");
    }
    t.push_str(
        "seeds_done,seeds,v1_mm_s,v1_err_mm_s,v2_mm_s,v2_err_mm_s,v1_minus_v2_mm_s,\
         v1_minus_v2_err_mm_s,kinetic_energy_mean,kinetic_energy_err,cycles_measured_total,\
         steps_per_cycle,wall_seconds_total,not_done\n",
    );
    let m = |s: Option<SeedMean>| {
        (
            s.map(|s| format!("{}", s.mean)).unwrap_or_default(),
            opt(s.and_then(|s| s.error)),
        )
    };
    for r in rows {
        for (_, v) in &r.params {
            let _ = write!(t, "{},", csv_text(v));
        }
        let (v1, e1) = m(r.v1);
        let (v2, e2) = m(r.v2);
        let (d, ed) = m(r.v1_minus_v2);
        let (en, ee) = m(r.energy);
        let _ = writeln!(
            t,
            "{},{},{v1},{e1},{v2},{e2},{d},{ed},{en},{ee},{},{},{},{}",
            r.done,
            r.points,
            r.cycles,
            r.steps_per_cycle,
            r.wall_seconds,
            csv_text(&r.not_done.join("; "))
        );
    }
    t
}

/// Writes DIR/points.csv and DIR/averaged.csv.
pub fn write_collected(dir: &Path, rows: &[Row]) -> Result<(PathBuf, PathBuf)> {
    let points = dir.join("points.csv");
    let averaged = dir.join("averaged.csv");
    // Shards of one sweep (Slurm array tasks) finish at the same time and each writes these:
    // a private temp file and a rename, so a reader never sees two writers' bytes mixed.
    for (path, text) in [
        (&points, points_csv(rows)),
        (&averaged, averaged_csv(&average_over_seeds(rows))),
    ] {
        let tmp = path.with_extension(format!("csv.{}.tmp", std::process::id()));
        std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok((points, averaged))
}

pub(super) fn report_bad_rows(rows: &[Row]) {
    for r in rows.iter().filter(|r| r.status != "done") {
        eprintln!("{} {}: {}", r.status, r.name, r.message);
    }
}
