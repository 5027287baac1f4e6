//! `control-cli launch SCENE`: starts analysis-node and sim-node as child processes on one
//! prefix, waits for the run to end, prints the results; Ctrl-C stops both cleanly.
//!
//! The analysis node starts first and the simulation waits for its subscriber before the
//! first step, so the analysis sees the whole run. The analysis subscribes losslessly: the
//! simulation waits for it, never for other subscribers, so its results equal a headless
//! `run` of the same scene while a viewer or recorder attached on the side cannot slow it. The binaries are looked up next to this
//! executable, then in `$GRANULAR_BIN_DIR`, then on `PATH`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use clap::Args;
use msgs::bus::{self, Bus};

use crate::error::{CliError, EXIT_ERROR, EXIT_INTERRUPTED};

#[derive(Debug, Clone, Args)]
pub struct LaunchArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Override a scene key, e.g. --set plate.frequency_hz=60 (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
    /// Results folder (default: `out/<scene file stem>`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Publish every K-th step only (K ≥ 1).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub stride: u64,
    /// Lossless for every subscriber, extra ones too (a recorder that must see every
    /// sample); a slow one then slows the run. Launch's own analysis is lossless without it.
    #[arg(long)]
    pub lossless: bool,
    /// Let launch's own analysis lose samples rather than pace the simulation (losses are
    /// counted in summary.json).
    #[arg(long, conflicts_with = "lossless")]
    pub lossy_analysis: bool,
    /// Drive cycles to run (default: the scene's relax + measure cycles); every cycle after
    /// the relaxation is measured.
    #[arg(long, conflicts_with = "forever")]
    pub cycles: Option<u64>,
    /// Run until `control-cli stop` or Ctrl-C.
    #[arg(long)]
    pub forever: bool,
    /// Relaxation cycles of an epoch started by a drive change.
    #[arg(long)]
    pub relax_cycles: Option<u64>,
    /// iceoryx2 prefix (default: $GRANULAR_IOX2_PREFIX, else `granular_`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Replace results already in --out.
    #[arg(long)]
    pub force: bool,
    /// Threads of the simulation's step, over spatial strips (worth it from about 10⁴
    /// particles).
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub threads: u64,
    /// LAMMPS dump, VTK time series and GIF of the run in --out, written by the analysis
    /// node from the samples it receives (all of them with --lossless).
    #[command(flatten)]
    pub exports: analysis_node::export::ExportArgs,
    /// No figures (tables and summaries only).
    #[arg(long)]
    pub no_figures: bool,
    /// Checkpoints of the simulation and the analysis in OUT/checkpoints at every K-th
    /// drive cycle boundary (the newest few kept); `--resume OUT` continues from them.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    pub checkpoint_every_cycles: Option<u64>,
    /// Continue the launch whose --out is DIR from the last cycle for which both the
    /// simulation and the analysis saved a checkpoint (same scene, --set and flags): only
    /// the cycles after it are computed again; cycle counts and epochs carry on.
    #[arg(long, value_name = "DIR", conflicts_with = "out")]
    pub resume: Option<PathBuf>,
}

/// Finds a sibling binary of this executable, else `$GRANULAR_BIN_DIR/name`, else `name` on PATH.
pub fn locate(name: &str) -> PathBuf {
    if let Ok(me) = std::env::current_exe() {
        if let Some(dir) = me.parent() {
            let candidate = dir.join(name);
            if candidate.is_file() {
                return candidate;
            }
        }
    }
    if let Ok(dir) = std::env::var("GRANULAR_BIN_DIR") {
        let candidate = Path::new(&dir).join(name);
        if candidate.is_file() {
            return candidate;
        }
    }
    PathBuf::from(name)
}

/// Sends SIGTERM (the nodes end cleanly on it).
pub fn terminate(child: &Child) {
    // SAFETY: kill(2) with a pid we spawned and have not reaped yet.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
}

fn wait_timeout(child: &mut Child, timeout: Duration) -> std::io::Result<Option<ExitStatus>> {
    let started = Instant::now();
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(Some(s));
        }
        if started.elapsed() > timeout {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Refuses a prefix on which a simulation (or a replay) already serves: our sim-node would be
/// refused, and our analysis would attach to the other run and write *its* results.
fn refuse_a_busy_prefix(watcher: &Bus, prefix: &str) -> Result<(), CliError> {
    use msgs::bus::iceoryx2::prelude::PortFactory;
    let Some(control) = watcher.control_if_running()? else {
        return Ok(());
    };
    if control.dynamic_config().number_of_servers() == 0 {
        return Ok(());
    }
    Err(CliError::new(
        EXIT_ERROR,
        format!(
            "another simulation already runs on the iceoryx2 prefix `{prefix}` (see control-cli \
             status --prefix {prefix}); nothing was started and nothing written. Stop it \
             (control-cli stop --prefix {prefix}) or give this run its own prefix (--prefix or {})",
            bus::PREFIX_ENV
        ),
    ))
}

/// Says why a child ended before the run did, in words (`exit status: 2` is not a reason).
fn describe(status: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(2), _) => "exited with code 2: bad usage, see its message above".into(),
        (Some(4), _) => {
            "exited with code 4: the scene is past the stability bound, see its message above"
                .into()
        }
        (Some(c), _) => format!("exited with code {c}, see its message above"),
        (None, Some(9)) => "was killed (SIGKILL; out of memory, or kill -9)".into(),
        (None, Some(s)) => format!("was ended by signal {s}"),
        (None, None) => status.to_string(),
    }
}

pub fn launch(args: LaunchArgs) -> Result<i32, CliError> {
    let prefix = bus::resolve_prefix(args.prefix.as_deref());
    bus::validate_prefix(&prefix)?;
    let out = args.resume.clone().or(args.out.clone()).unwrap_or_else(|| {
        let stem = args
            .scene
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "run".into());
        PathBuf::from("out").join(stem)
    });
    let checkpoints = out.join("checkpoints");
    if (args.checkpoint_every_cycles.is_some() || args.resume.is_some()) && args.stride != 1 {
        return Err(CliError::new(
            EXIT_ERROR,
            "checkpoints need --stride 1: the analysis saves at the sample that opens a cycle, \
             which a stride may not publish"
                .to_string(),
        ));
    }
    // The cycle both nodes resume from: the newest that both saved.
    let resume_cycle = match &args.resume {
        None => None,
        Some(dir) => {
            let sim = msgs::checkpoint::cycles_in(&checkpoints, "sim-node");
            let analysis = msgs::checkpoint::cycles_in(&checkpoints, "analysis-node");
            match analysis.iter().rev().find(|c| sim.contains(c)) {
                Some(&c) => Some(c),
                None => {
                    return Err(CliError::new(
                        EXIT_ERROR,
                        format!(
                            "{} holds no cycle that both the simulation ({sim:?}) and the analysis \
                             ({analysis:?}) saved; --resume needs a launch run with --checkpoint-every-cycles",
                            dir.join("checkpoints").display()
                        ),
                    ))
                }
            }
        }
    };
    if out.join("summary.json").exists() && !args.force && args.resume.is_none() {
        return Err(CliError::new(
            EXIT_ERROR,
            format!(
                "{} already holds results (summary.json); choose another --out or pass --force to replace them",
                out.display()
            ),
        ));
    }
    // Fail early, with the scene's own message, rather than in a child.
    msgs::Scene::load(&args.scene, &args.set)
        .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?;
    // Our node catches Ctrl-C / SIGTERM for us; the children get their own SIGINT from the
    // terminal and end cleanly on it, or our SIGTERM.
    let watcher = Bus::new("control-cli-launch", &prefix)?;
    // Nodes of killed processes would otherwise linger in `node list` and in the services.
    let _ = bus::remove_dead_nodes(&prefix);
    watcher.cleanup_dead_nodes();
    refuse_a_busy_prefix(&watcher, &prefix)?;
    // Before any child starts: a folder that takes data, and with --force no earlier epoch
    // or run folder left beside the new result.
    crate::outdir::prepare(&out, args.force)?;
    let spawn_error = |what: &str, e: std::io::Error| {
        CliError::new(EXIT_ERROR, format!("cannot start {what} ({e}); build it (cargo build) or put it on PATH / in $GRANULAR_BIN_DIR"))
    };
    let mut analysis_cmd = Command::new(locate("analysis-node"));
    analysis_cmd
        .arg("--out")
        .arg(&out)
        .arg("--once")
        .env(bus::PREFIX_ENV, &prefix);
    if !args.lossy_analysis {
        analysis_cmd.arg("--lossless");
    }
    if let Some(r) = args.relax_cycles {
        analysis_cmd.arg("--relax-cycles").arg(r.to_string());
    }
    if args.force {
        analysis_cmd.arg("--force");
    }
    analysis_cmd.args(args.exports.to_args());
    let mut checkpoint_args = Vec::new();
    if let Some(k) = args.checkpoint_every_cycles {
        checkpoint_args.extend([
            "--checkpoint-every-cycles".into(),
            k.to_string().into(),
            "--checkpoint-dir".into(),
            checkpoints.clone().into_os_string(),
        ]);
    }
    if let Some(c) = resume_cycle {
        checkpoint_args.extend([
            "--resume".into(),
            checkpoints.clone().into_os_string(),
            "--resume-cycle".into(),
            c.to_string().into(),
        ]);
    }
    let checkpoint_args: Vec<std::ffi::OsString> = checkpoint_args;
    analysis_cmd.args(&checkpoint_args);
    if args.no_figures {
        analysis_cmd.arg("--no-figures");
    }
    let mut analysis = analysis_cmd
        .spawn()
        .map_err(|e| spawn_error("analysis-node", e))?;
    let mut sim_cmd = Command::new(locate("sim-node"));
    sim_cmd
        .arg(&args.scene)
        .arg("--stride")
        .arg(args.stride.to_string())
        .arg("--wait-for-subscribers")
        .arg("1");
    sim_cmd.env(bus::PREFIX_ENV, &prefix);
    for s in &args.set {
        sim_cmd.arg("--set").arg(s);
    }
    if args.threads != 1 {
        sim_cmd.arg("--threads").arg(args.threads.to_string());
    }
    if args.lossless {
        sim_cmd.arg("--lossless");
    }
    if let Some(c) = args.cycles {
        sim_cmd.arg("--cycles").arg(c.to_string());
    }
    sim_cmd.args(&checkpoint_args);
    if args.forever {
        sim_cmd.arg("--forever");
    }
    let mut sim = match sim_cmd.spawn() {
        Ok(c) => c,
        Err(e) => {
            terminate(&analysis);
            let _ = analysis.wait();
            return Err(spawn_error("sim-node", e));
        }
    };
    eprintln!(
        "launch: sim-node pid {}, analysis-node pid {}, prefix `{prefix}`, results in {}",
        sim.id(),
        analysis.id(),
        out.display()
    );
    let mut interrupted = false;
    let sim_status = loop {
        if let Some(s) = sim
            .try_wait()
            .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?
        {
            break s;
        }
        if let Some(s) = analysis
            .try_wait()
            .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?
        {
            // The analysis ended first (an error): the simulation alone is of no use.
            eprintln!(
                "launch: analysis-node {} before the run ended; stopping sim-node",
                describe(&s)
            );
            terminate(&sim);
            let _ = sim.wait();
            return Ok(if s.success() { 0 } else { EXIT_ERROR });
        }
        if watcher.node().wait(Duration::from_millis(50)).is_err() {
            interrupted = true;
            terminate(&sim);
            let s = wait_timeout(&mut sim, Duration::from_secs(10))
                .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?;
            break match s {
                Some(s) => s,
                None => {
                    let _ = sim.kill();
                    sim.wait()
                        .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?
                }
            };
        }
    };
    if !interrupted && !sim_status.success() {
        // The run is over: the analysis writes what it has now rather than waiting for a
        // publisher that will not come back.
        eprintln!(
            "launch: sim-node {} before the run ended; stopping analysis-node (it writes what it has)",
            describe(&sim_status)
        );
        terminate(&analysis);
    }
    // The analysis sees the end of the run (or the publisher vanish) and writes its files.
    let analysis_status = match wait_timeout(&mut analysis, Duration::from_secs(30))
        .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?
    {
        Some(s) => s,
        None => {
            eprintln!(
                "launch: analysis-node did not finish within 30 s of the run's end; stopping it"
            );
            terminate(&analysis);
            analysis
                .wait()
                .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?
        }
    };
    let summary = out.join("summary.json");
    if summary.is_file() {
        eprintln!("launch: results in {}", summary.display());
    }
    if interrupted {
        return Ok(EXIT_INTERRUPTED);
    }
    if !sim_status.success() {
        eprintln!("launch: sim-node failed ({sim_status})");
        return Ok(EXIT_ERROR);
    }
    if !analysis_status.success() {
        eprintln!("launch: analysis-node failed ({analysis_status})");
        return Ok(EXIT_ERROR);
    }
    Ok(0)
}
