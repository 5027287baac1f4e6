//! The options the bus subcommands share (prefix, timeout, output format), in a module of
//! their own so that the subcommands' modules and `commands` need not import each other.

use clap::Args;

/// Options every bus subcommand takes.
#[derive(Debug, Clone, Args)]
pub struct BusOptions {
    /// iceoryx2 prefix of the run (default: $GRANULAR_IOX2_PREFIX, else `granular_`).
    #[arg(long, global = true)]
    pub prefix: Option<String>,
    /// Seconds to wait for the simulation's answer.
    #[arg(long, global = true, default_value_t = 5.0, value_parser = crate::args::seconds)]
    pub timeout: f64,
    /// Print JSON instead of text (the same as --format json).
    #[arg(long, global = true)]
    pub json: bool,
    /// Output format: a table for people, JSON (one value per line) for scripts.
    #[arg(long, global = true, value_enum, value_name = "FORMAT")]
    pub format: Option<Format>,
}

/// The options of a command that reads the bus and prints results but asks the simulation
/// nothing, so it has no answer to wait for (`record`, `replay`).
#[derive(Debug, Clone, Args)]
pub struct ReaderOptions {
    /// iceoryx2 prefix of the run (default: $GRANULAR_IOX2_PREFIX, else `granular_`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print JSON instead of text (the same as --format json).
    #[arg(long)]
    pub json: bool,
    /// Output format: a table for people, JSON (one value per line) for scripts.
    #[arg(long, value_enum, value_name = "FORMAT")]
    pub format: Option<Format>,
}

impl ReaderOptions {
    /// Folds `--format json` into `json`, which every command reads.
    pub fn normalize(&mut self) {
        if self.format == Some(Format::Json) {
            self.json = true;
        }
    }
}

/// The options of a command that asks the simulation but prints no table (`view`).
#[derive(Debug, Clone, Args)]
pub struct SteerOptions {
    /// iceoryx2 prefix of the run (default: $GRANULAR_IOX2_PREFIX, else `granular_`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Seconds to wait for a simulation to appear and for its answers.
    #[arg(long, default_value_t = 5.0, value_name = "S")]
    pub timeout: f64,
}

/// The `--prefix` of a command that only looks at the prefix's files (`clean`).
#[derive(Debug, Clone, Args)]
pub struct PrefixOption {
    /// iceoryx2 prefix whose files to remove (default: $GRANULAR_IOX2_PREFIX, else `granular_`).
    #[arg(long)]
    pub prefix: Option<String>,
}

/// `--format table|json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Table,
    Json,
}

impl BusOptions {
    /// Folds `--format json` into `json`, which every command reads.
    pub fn normalize(&mut self) {
        if self.format == Some(Format::Json) {
            self.json = true;
        }
    }
}
