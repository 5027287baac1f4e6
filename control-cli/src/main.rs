//! `control-cli`: the operator's tool for the vibrated granular bed.
//!
//! `run` simulates a scene headless (engine and analysis in one process); the other
//! subcommands talk to running nodes over the bus.

mod bench;
mod commands;
mod completions;
mod figures;
mod headless;
mod launch;
mod record;
mod study;
mod sweep;
mod topic;
mod view;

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
    /// Run a parameter sweep, one headless child per point; `sweep plan`, `sweep collect`.
    Sweep(sweep::SweepArgs),
    /// Draw a figure of the paper (PNG, SVG, CSV, JSON) from its scenes: fig1a ... fig4, claims, all.
    Figure(figures::FigureArgs),
    /// Studies of the numerics: `study accuracy` (work-precision and stability map).
    Study(study::StudyArgs),
    /// Time a scene on this machine per integrator and thread count (no bus, no analysis).
    Bench(bench::BenchArgs),
    #[command(flatten)]
    Bus(commands::BusCommand),
    /// Record the states of a run to FILE (bincode frames with an index).
    Record(record::RecordArgs),
    /// Publish a recording again on a prefix, e.g. for an analysis node.
    Replay(record::ReplayArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions(completions::CompletionsArgs),
    /// Live terminal view of a running simulation; keys change f and A0 and pause.
    View(view::ViewArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => headless::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Figure(args) => figures::run(args),
        Command::Study(args) => study::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Bus(command) => commands::run(command),
        Command::Record(args) => record::exit_with(record::record(args)),
        Command::Replay(args) => record::exit_with(record::replay(args)),
        Command::View(args) => record::exit_with(view::run(args)),
        Command::Completions(args) => {
            completions::run(args, <Cli as clap::CommandFactory>::command())
        }
    };
    if let Err(e) = result {
        eprintln!("Error: {e:#}");
        std::process::exit(1);
    }
}
