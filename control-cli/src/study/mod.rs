//! `control-cli study accuracy`: what accuracy costs in time.
//!
//! For each integrator the engine offers (Gear 5th order and velocity Verlet, f64 only) and a
//! ladder of steps per cycle from the a-priori stability bound to 16× finer plus the
//! paper's 2000-6000, the study measures the two-body collision against docs/model.md §3, a
//! short trajectory of the Fig. 1 scene against a finer reference, the energy ledger's
//! residual, and v1, v2, ⟨E⟩ after the relaxation; each point carries the wall time per
//! simulated cycle. Then the stability map: the measured largest stable step of the hard
//! cases against the engine's `StepBound`. Output: CSV, figures and a markdown report
//! (ACCURACY.md with `--doc`).

mod accuracy;
mod figures;
pub(crate) mod machine;
pub(crate) mod measure;
mod report;
mod scenes;
mod stability;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};

#[derive(Debug, Args)]
pub struct StudyArgs {
    #[command(subcommand)]
    pub study: StudyCommand,
}

#[derive(Debug, Subcommand)]
pub enum StudyCommand {
    /// Work-precision study and stability map of both integrators.
    Accuracy(AccuracyArgs),
}

#[derive(Debug, Args)]
pub struct AccuracyArgs {
    /// Folder of the CSV tables, figures and report.md.
    #[arg(long, default_value = "out/accuracy", value_name = "DIR")]
    pub out: PathBuf,
    /// A small ladder and short runs (under a minute), to check that everything works.
    #[arg(long)]
    pub quick: bool,
    /// Also write the report to this file (figure links relative to it), e.g. ACCURACY.md.
    #[arg(long, value_name = "FILE")]
    pub doc: Option<PathBuf>,
    /// Leave out the stability map.
    #[arg(long)]
    pub no_stability: bool,
    /// Regenerate the committed results: --out figures/accuracy --doc ACCURACY.md (tracked
    /// files, so they change only when asked for).
    #[arg(long, conflicts_with_all = ["out", "doc", "quick"])]
    pub update_committed: bool,
}

/// Where `--update-committed` writes: the tracked copies that ACCURACY.md links to.
const COMMITTED_OUT: &str = "figures/accuracy";
const COMMITTED_DOC: &str = "ACCURACY.md";

pub fn run(args: StudyArgs) -> Result<()> {
    match args.study {
        StudyCommand::Accuracy(a) => accuracy_study(a),
    }
}

fn accuracy_study(mut args: AccuracyArgs) -> Result<()> {
    if args.update_committed {
        args.out = PathBuf::from(COMMITTED_OUT);
        args.doc = Some(PathBuf::from(COMMITTED_DOC));
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let started = Instant::now();
    let cpu0 = cpu_seconds();
    let machine = machine::Machine::now();
    let (plan, stability_plan) = if args.quick {
        (accuracy::Plan::quick(), stability::StabilityPlan::quick())
    } else {
        (accuracy::Plan::full(), stability::StabilityPlan::full())
    };
    let results = accuracy::run(&plan)?;
    let accuracy_seconds = started.elapsed().as_secs_f64();
    let edges = if args.no_stability {
        Vec::new()
    } else {
        stability::run(&stability_plan)?
    };
    let facts = report::Facts {
        quick: args.quick,
        committed: args.update_committed,
        wall_seconds: started.elapsed().as_secs_f64(),
        accuracy_seconds,
        cpu_seconds: cpu_seconds() - cpu0,
        machine,
        plan,
        stability_plan,
    };
    report::write(&args.out, args.doc.as_deref(), &results, &edges, &facts)?;
    eprintln!(
        "study: done in {:.0} s ({:.0} s of CPU); results in {}",
        facts.wall_seconds,
        facts.cpu_seconds,
        args.out.display()
    );
    Ok(())
}

/// CPU time of this process so far (user + system), s.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage writes into the struct we own; RUSAGE_SELF is always valid.
    let usage = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        u
    };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(usage.ru_utime) + t(usage.ru_stime)
}
