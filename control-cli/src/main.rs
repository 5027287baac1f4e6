//! `control-cli`: the operator's tool for the vibrated granular bed.
//!
//! `run` simulates a scene headless (engine and analysis in one process); the other
//! subcommands talk to running nodes over the bus.

mod commands;
mod headless;
mod launch;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "control-cli",
    version,
    about = "Run, launch and steer the vibrated granular bed"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scene headless: engine and analysis in one process, results in --out.
    Run(headless::RunArgs),
    #[command(flatten)]
    Bus(commands::BusCommand),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => headless::run(args),
        Command::Bus(command) => commands::run(command),
    };
    if let Err(e) = result {
        eprintln!("Error: {e:#}");
        std::process::exit(1);
    }
}
