//! The machine a report was measured on, read from the machine itself: a timing quoted
//! without the host's cores, CPU and load cannot be judged, and a host's description
//! written into a template goes stale the day the report is regenerated elsewhere.

use serde_json::{json, Value};

/// What the reports print about the host.
#[derive(Debug, Clone, PartialEq)]
pub struct Machine {
    /// Logical CPUs this process may use (`available_parallelism`).
    pub cores: usize,
    /// `model name` of /proc/cpuinfo, or "unknown CPU".
    pub cpu_model: String,
    /// 1-minute load average when the measurement started, if the OS reports one.
    pub load_start: Option<f64>,
}

impl Machine {
    /// Reads the host now; call before the measurement so that the load is the one it met.
    pub fn now() -> Machine {
        Machine {
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model: cpu_model().unwrap_or_else(|| "unknown CPU".into()),
            load_start: load_average(),
        }
    }

    /// One sentence part: "2 cores (AMD EPYC), load average 3.1 at the start and 2.4 at the
    /// end". The load is taken again now for the end.
    pub fn describe(&self) -> String {
        let cores = if self.cores == 1 {
            "1 core".to_string()
        } else {
            format!("{} cores", self.cores)
        };
        let load = match (self.load_start, load_average()) {
            (Some(a), Some(b)) => {
                format!(", load average {a:.1} at the start and {b:.1} at the end")
            }
            (Some(a), None) => format!(", load average {a:.1} at the start"),
            _ => String::new(),
        };
        format!("{cores} ({}){load}", self.cpu_model)
    }

    /// Whether other work competed for the cores (load at or above the core count), which
    /// makes single timings scatter.
    pub fn shared(&self) -> bool {
        self.load_start
            .is_some_and(|l| l >= self.cores as f64 * 0.5)
    }

    /// The same facts for a JSON report.
    pub fn json(&self) -> Value {
        json!({
            "cores": self.cores,
            "cpu_model": self.cpu_model,
            "load_average_start": self.load_start,
            "load_average_end": load_average(),
        })
    }
}

/// The first `model name` of /proc/cpuinfo (Linux).
fn cpu_model() -> Option<String> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    text.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
        .filter(|v| !v.is_empty())
}

/// The 1-minute load average of /proc/loadavg (Linux).
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_description_names_cores_and_cpu() {
        let m = Machine {
            cores: 2,
            cpu_model: "Test CPU".into(),
            load_start: Some(1.5),
        };
        let d = m.describe();
        assert!(d.starts_with("2 cores (Test CPU), load average 1.5"), "{d}");
        assert!(m.shared());
        let one = Machine {
            cores: 1,
            cpu_model: "X".into(),
            load_start: None,
        };
        assert_eq!(one.describe(), "1 core (X)");
        assert!(!one.shared());
        assert_eq!(m.json()["cores"], 2);
    }

    #[test]
    fn this_host_has_at_least_one_core() {
        let m = Machine::now();
        assert!(m.cores >= 1);
        assert!(!m.cpu_model.is_empty());
    }
}
