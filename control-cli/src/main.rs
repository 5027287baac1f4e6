//! `control-cli`: the operator's tool for the vibrated granular bed.
//!
//! `run` simulates a scene headless (engine and analysis in one process); the other
//! subcommands talk to running nodes over the bus.

mod args;
mod bench;
mod commands;
mod completions;
mod figures;
mod headless;
mod launch;
mod outdir;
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
    msgs::bus::hangup_ends_the_run();
    quiet_broken_pipe();
    // A closed stdout (`control-cli status | head -1`) makes `println!` panic; unwinding
    // drops the command's bus node (its shared memory goes with it), and here the process
    // ends quietly, as other Unix tools do on SIGPIPE.
    let result = std::panic::catch_unwind(|| {
        let cli = Cli::parse();
        dispatch(cli.command)
    });
    match result {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            eprintln!("Error: {e:#}");
            std::process::exit(exit_code(&e));
        }
        Err(payload) if is_broken_pipe(payload.as_ref()) => {
            std::process::exit(commands::EXIT_BROKEN_PIPE)
        }
        Err(payload) => std::panic::resume_unwind(payload),
    }
}

fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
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
    }
}

/// The exit code of an error that reached `main`: a scene past the stability bound is a
/// refusal (4, as for a drive change past it), anything else 1.
fn exit_code(e: &anyhow::Error) -> i32 {
    let unstable = e.chain().any(|c| {
        matches!(
            c.downcast_ref::<sim_node::engine::EngineError>(),
            Some(sim_node::engine::EngineError::Unstable { .. })
        )
    });
    if unstable {
        commands::EXIT_REFUSED
    } else {
        commands::EXIT_ERROR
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
