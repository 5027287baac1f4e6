//! The one error type of `control-cli`, and the exit code each kind maps to (the table in
//! `commands.rs`). `main` is the only place that turns it into a message and an exit code.

use msgs::bus::BusError;

/// Exit codes a script can rely on (the table in `commands.rs`).
pub const EXIT_ERROR: i32 = 1;
pub const EXIT_NO_SIMULATION: i32 = 3;
pub const EXIT_REFUSED: i32 = 4;
pub const EXIT_TIMEOUT: i32 = 5;
pub const EXIT_INTERRUPTED: i32 = 130;
/// 128 + SIGPIPE: stdout was closed (`| head -1`); what a shell reports for a tool that
/// SIGPIPE ended. Nothing is printed.
pub const EXIT_BROKEN_PIPE: i32 = 141;

/// Why a command failed; the message says what is wrong and how to get on.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Exit 1: anything not below.
    #[error("{0}")]
    Failed(String),
    /// Exit 3: no simulation serves on the prefix.
    #[error("{0}")]
    NoSimulation(String),
    /// Exit 4: out of range (checked before sending), refused by the simulation, or a scene
    /// past the stability bound.
    #[error("{0}")]
    Refused(String),
    /// Exit 5: the simulation did not answer in time.
    #[error("{0}")]
    Timeout(String),
    /// Exit 130: SIGINT, SIGTERM or SIGHUP; the command stopped cleanly.
    #[error("{0}")]
    Interrupted(String),
    /// Exit 141: stdout was closed (`| head -1`); nothing is printed.
    #[error("stdout was closed")]
    BrokenPipe,
}

impl CliError {
    /// The kind that exit code `code` stands for, with `message`.
    pub fn new(code: i32, message: impl Into<String>) -> CliError {
        let m = message.into();
        match code {
            EXIT_NO_SIMULATION => CliError::NoSimulation(m),
            EXIT_REFUSED => CliError::Refused(m),
            EXIT_TIMEOUT => CliError::Timeout(m),
            EXIT_INTERRUPTED => CliError::Interrupted(m),
            EXIT_BROKEN_PIPE => CliError::BrokenPipe,
            _ => CliError::Failed(m),
        }
    }

    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Failed(_) => EXIT_ERROR,
            CliError::NoSimulation(_) => EXIT_NO_SIMULATION,
            CliError::Refused(_) => EXIT_REFUSED,
            CliError::Timeout(_) => EXIT_TIMEOUT,
            CliError::Interrupted(_) => EXIT_INTERRUPTED,
            CliError::BrokenPipe => EXIT_BROKEN_PIPE,
        }
    }

    /// Prints the message to stderr (nothing for a closed stdout).
    pub fn report(&self) {
        if !matches!(self, CliError::BrokenPipe) {
            eprintln!("Error: {self}");
        }
    }
}

impl From<anyhow::Error> for CliError {
    /// A scene past the stability bound is a refusal (4), as a drive change past it is;
    /// anything else an error (1), with its whole chain of causes.
    fn from(e: anyhow::Error) -> Self {
        let unstable = e.chain().any(|c| {
            matches!(
                c.downcast_ref::<sim_node::engine::EngineError>(),
                Some(sim_node::engine::EngineError::Unstable { .. })
            )
        });
        if unstable {
            CliError::Refused(format!("{e:#}"))
        } else {
            CliError::Failed(format!("{e:#}"))
        }
    }
}

impl From<BusError> for CliError {
    fn from(e: BusError) -> Self {
        CliError::Failed(e.to_string())
    }
}

impl From<analysis_node::export::ExportError> for CliError {
    fn from(e: analysis_node::export::ExportError) -> Self {
        CliError::Failed(format!("{:#}", anyhow::Error::from(e)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_keeps_its_exit_code() {
        for code in [1, 3, 4, 5, 130, 141] {
            assert_eq!(CliError::new(code, "m").exit_code(), code);
        }
        assert_eq!(CliError::new(42, "m").exit_code(), 1);
        let unstable = anyhow::Error::new(sim_node::engine::EngineError::Unstable {
            integrator: "gear5".into(),
            dt: 1.0,
            bound: 0.1,
            rule: "r".into(),
            omega_max: 1.0,
            c_max: 1.0,
            steps_per_cycle: 4,
            min_steps_per_cycle: 40,
        })
        .context("scene");
        assert_eq!(CliError::from(unstable).exit_code(), 4);
        assert_eq!(CliError::from(anyhow::anyhow!("x")).exit_code(), 1);
    }
}
