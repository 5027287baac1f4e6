//! `control-cli`: the operator's tool for the vibrated granular bed.
//!
//! `run` simulates a scene headless (engine and analysis in one process); the other
//! subcommands talk to running nodes over the bus.

mod args;
mod bench;
mod commands;
mod completions;
mod error;
mod figures;
mod headless;
mod launch;
mod options;
mod outdir;
mod record;
mod study;
mod sweep;
mod topic;
mod view;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use error::CliError;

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

fn main() -> ExitCode {
    msgs::bus::hangup_ends_the_run();
    quiet_broken_pipe();
    // A closed stdout (`control-cli status | head -1`) makes `println!` panic; unwinding
    // drops the command's bus node (its shared memory goes with it), and here the process
    // ends quietly, as other Unix tools do on SIGPIPE.
    let outcome = std::panic::catch_unwind(|| match Cli::try_parse() {
        Ok(cli) => dispatch(cli.command),
        Err(usage) => {
            // Help and version go to stdout with 0; bad usage to stderr with 2.
            let _ = usage.print();
            Ok(usage.exit_code())
        }
    });
    let code = match outcome {
        Ok(Ok(code)) => code,
        Ok(Err(e)) => {
            e.report();
            e.exit_code()
        }
        Err(payload) if is_broken_pipe(payload.as_ref()) => commands::EXIT_BROKEN_PIPE,
        Err(payload) => std::panic::resume_unwind(payload),
    };
    ExitCode::from(u8::try_from(code).unwrap_or(1))
}

/// Runs one subcommand; its exit code, or the error `main` reports.
fn dispatch(command: Command) -> Result<i32, CliError> {
    let done = |r: anyhow::Result<()>| r.map(|()| 0).map_err(CliError::from);
    match command {
        Command::Run(args) => done(headless::run(args)),
        Command::Sweep(args) => done(sweep::run(args)),
        Command::Figure(args) => done(figures::run(args)),
        Command::Study(args) => done(study::run(args)),
        Command::Bench(args) => done(bench::run(args)),
        Command::Bus(command) => commands::run(command),
        Command::Record(args) => record::record(args),
        Command::Replay(args) => record::replay(args),
        Command::View(args) => view::run(args),
        Command::Completions(args) => done(completions::run(
            args,
            <Cli as clap::CommandFactory>::command(),
        )),
    }
}

/// Whether a panic is `println!` (or a completion generator) finding stdout closed.
fn is_broken_pipe(payload: &(dyn std::any::Any + Send)) -> bool {
    let text = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or("");
    text.contains("Broken pipe") || text.contains("os error 32")
}

/// Keeps the default panic message for real panics, and none for a closed stdout.
fn quiet_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !is_broken_pipe(info.payload()) {
            default(info);
        }
    }));
}
