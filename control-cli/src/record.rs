//! `control-cli record -o FILE` and `control-cli replay FILE [--rate x]`: a run's samples on
//! disk, and back on the bus, so that an analysis node (or a viewer, or `topic echo`) can be
//! run against a recorded run and give the same numbers as live.
//!
//! ## The file (`.grec`)
//!
//! ```text
//! magic  "GRANREC1"                        8 bytes
//! u32 LE scene length, scene bytes         the scene exactly as published (bincode)
//! frames: u32 LE length, bincode(Frame)    one per received sample, in arrival order
//! index:  bincode(Index)                   step, sequence and byte offset of every frame
//! u64 LE offset of the index, "GRANIDX1"   the last 16 bytes
//! ```
//!
//! A reader seeks to any step through the index. A recording cut short (the recorder killed)
//! has no index; the reader rebuilds it by walking the length prefixes, and drops a torn last
//! frame. Floating-point numbers are stored as their bits: a replay is bit for bit the run.
//!
//! ## Lossless
//!
//! The recorder is one more states subscriber. Backpressure is the publisher's choice, so the
//! recording is complete when the simulation runs `--lossless` (it then waits for the
//! recorder); otherwise samples the recorder could not keep up with are lost, and counted
//! (sequence gaps, in the index and on stderr). `replay` publishes losslessly by default.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use msgs::bus::{self, events, iceoryx2, Bus};
use msgs::control::{Command, ControlReply, ControlRequest, ReplyStatus, RunState};
use msgs::{ParticleState, Scene, StepHeader};
use serde::{Deserialize, Serialize};

use crate::commands::{CliError, ReaderOptions, EXIT_ERROR, EXIT_INTERRUPTED};
use crate::topic::{attach, follow_states, End};
use analysis_node::export::{ExportArgs, Exports};

const MAGIC: &[u8; 8] = b"GRANREC1";
const INDEX_MAGIC: &[u8; 8] = b"GRANIDX1";

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// [`StepHeader`] as stored (the wire type has no serde derive: it is plain shared memory).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeaderRecord {
    pub step: u64,
    pub time: f64,
    pub phase: f64,
    pub frequency: f64,
    pub amplitude: f64,
    pub modulation: f64,
    pub cycle: u64,
    pub sequence: u64,
    pub scene_id: u64,
    pub drive_revision: u64,
    pub particle_count: u64,
    pub time_step: f64,
}

impl From<&StepHeader> for HeaderRecord {
    fn from(h: &StepHeader) -> Self {
        HeaderRecord {
            step: h.step,
            time: h.time,
            phase: h.phase,
            frequency: h.frequency,
            amplitude: h.amplitude,
            modulation: h.modulation,
            cycle: h.cycle,
            sequence: h.sequence,
            scene_id: h.scene_id,
            drive_revision: h.drive_revision,
            particle_count: h.particle_count,
            time_step: h.time_step,
        }
    }
}

impl From<&HeaderRecord> for StepHeader {
    fn from(h: &HeaderRecord) -> Self {
        StepHeader {
            step: h.step,
            time: h.time,
            phase: h.phase,
            frequency: h.frequency,
            amplitude: h.amplitude,
            modulation: h.modulation,
            cycle: h.cycle,
            sequence: h.sequence,
            scene_id: h.scene_id,
            drive_revision: h.drive_revision,
            particle_count: h.particle_count,
            time_step: h.time_step,
        }
    }
}

/// One sample: the header and, per particle, x, y, vx, vy, x_unwrapped, diameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    pub header: HeaderRecord,
    pub particles: Vec<[f64; 6]>,
}

impl Frame {
    /// The frame of a sample; what `RecordWriter::push` writes the encoding of.
    #[cfg_attr(not(test), allow(dead_code))]
    pub fn from_sample(header: &StepHeader, states: &[ParticleState]) -> Frame {
        Frame {
            header: header.into(),
            particles: states
                .iter()
                .map(|p| [p.x, p.y, p.vx, p.vy, p.x_unwrapped, p.diameter])
                .collect(),
        }
    }

    pub fn header(&self) -> StepHeader {
        (&self.header).into()
    }

    pub fn state(&self, i: usize) -> ParticleState {
        let [x, y, vx, vy, x_unwrapped, diameter] = self.particles[i];
        ParticleState {
            x,
            y,
            vx,
            vy,
            x_unwrapped,
            diameter,
        }
    }

    pub fn states(&self) -> Vec<ParticleState> {
        (0..self.particles.len()).map(|i| self.state(i)).collect()
    }
}

/// Where each frame is.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Index {
    /// (step, sequence, byte offset of the frame's length prefix).
    pub frames: Vec<(u64, u64, u64)>,
    /// Samples the recorder missed (sequence gaps).
    pub lost: u64,
}

/// Writes a recording.
pub struct RecordWriter {
    out: BufWriter<File>,
    path: PathBuf,
    offset: u64,
    index: Index,
    expected: Option<u64>,
    buffer: Vec<u8>,
}

impl RecordWriter {
    pub fn create(path: &Path, scene_bytes: &[u8]) -> std::io::Result<RecordWriter> {
        let mut out = BufWriter::with_capacity(1 << 20, File::create(path)?);
        out.write_all(MAGIC)?;
        out.write_all(&(scene_bytes.len() as u32).to_le_bytes())?;
        out.write_all(scene_bytes)?;
        Ok(RecordWriter {
            out,
            path: path.to_path_buf(),
            offset: (MAGIC.len() + 4 + scene_bytes.len()) as u64,
            index: Index::default(),
            expected: None,
            buffer: Vec::new(),
        })
    }

    #[cfg(test)]
    pub fn push(&mut self, header: &StepHeader, states: &[ParticleState]) -> std::io::Result<()> {
        self.encode(header, states)?;
        self.write_encoded(header)
    }

    /// Counts a sample left out on purpose (`--stride`): not a loss.
    pub fn skip(&mut self, header: &StepHeader) {
        self.count_losses(header);
    }

    fn count_losses(&mut self, header: &StepHeader) {
        if let Some(e) = self.expected {
            self.index.lost += header.sequence.saturating_sub(e);
        }
        self.expected = Some(header.sequence + 1);
    }

    /// The size the file would have with the encoded frame and the index written: what a
    /// `--max-size` cap is checked against before the frame is written.
    pub fn size_with_encoded(&self) -> u64 {
        // bincode's varints: at most 9 bytes per u64 of an index entry, plus the trailer.
        let index = (self.index.frames.len() as u64 + 1) * 27 + 16;
        self.offset + 4 + self.buffer.len() as u64 + index + 16
    }

    /// Encodes a frame into the buffer (`write_encoded` writes it).
    pub fn encode(&mut self, header: &StepHeader, states: &[ParticleState]) -> std::io::Result<()> {
        // The bincode encoding of `Frame::from_sample(header, states)`, without building it:
        // the header, the length as bincode writes a sequence's, then every f64's bits in
        // little-endian order (what bincode writes for `[f64; 6]`). The reader decodes it
        // as a `Frame` (a unit test holds the two equal).
        self.buffer.clear();
        bincode::serde::encode_into_std_write(
            HeaderRecord::from(header),
            &mut self.buffer,
            config(),
        )
        .map_err(std::io::Error::other)?;
        bincode::serde::encode_into_std_write(states.len() as u64, &mut self.buffer, config())
            .map_err(std::io::Error::other)?;
        self.buffer.reserve(states.len() * 48);
        for p in states {
            for v in [p.x, p.y, p.vx, p.vy, p.x_unwrapped, p.diameter] {
                self.buffer.extend_from_slice(&v.to_le_bytes());
            }
        }
        Ok(())
    }

    /// Writes the frame `encode` left in the buffer.
    pub fn write_encoded(&mut self, header: &StepHeader) -> std::io::Result<()> {
        self.count_losses(header);
        self.out
            .write_all(&(self.buffer.len() as u32).to_le_bytes())?;
        self.out.write_all(&self.buffer)?;
        self.index
            .frames
            .push((header.step, header.sequence, self.offset));
        self.offset += 4 + self.buffer.len() as u64;
        Ok(())
    }

    pub fn frames(&self) -> usize {
        self.index.frames.len()
    }

    /// Bytes of frames written so far (the header included, the index not).
    pub fn size_written(&self) -> u64 {
        self.offset
    }

    pub fn lost(&self) -> u64 {
        self.index.lost
    }

    /// Writes the index and the trailer.
    pub fn finish(mut self) -> std::io::Result<(PathBuf, Index)> {
        let bytes =
            bincode::serde::encode_to_vec(&self.index, config()).map_err(std::io::Error::other)?;
        self.out.write_all(&bytes)?;
        self.out.write_all(&self.offset.to_le_bytes())?;
        self.out.write_all(INDEX_MAGIC)?;
        self.out.flush()?;
        Ok((self.path, self.index))
    }
}

/// Reads a recording: the scene, the index, any frame.
pub struct RecordReader {
    file: BufReader<File>,
    pub scene_bytes: Vec<u8>,
    pub scene: Scene,
    pub index: Index,
    /// False when the index was rebuilt (the recording was cut short).
    pub complete: bool,
}

fn bad(path: &Path, what: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        format!("{} is not a readable recording: {what}", path.display()),
    )
}

impl RecordReader {
    pub fn open(path: &Path) -> std::io::Result<RecordReader> {
        let mut file = BufReader::new(File::open(path)?);
        let len = file.get_ref().metadata()?.len();
        let mut magic = [0u8; 8];
        file.read_exact(&mut magic)
            .map_err(|_| bad(path, "too short"))?;
        if &magic != MAGIC {
            return Err(bad(path, "no GRANREC1 magic"));
        }
        let mut n = [0u8; 4];
        file.read_exact(&mut n)?;
        let mut scene_bytes = vec![0u8; u32::from_le_bytes(n) as usize];
        file.read_exact(&mut scene_bytes)
            .map_err(|_| bad(path, "the scene is cut"))?;
        let scene = Scene::from_bytes(&scene_bytes).map_err(|e| bad(path, e))?;
        let first_frame = (MAGIC.len() + 4 + scene_bytes.len()) as u64;
        // The trailer, if the recorder finished.
        let mut index = None;
        if len >= first_frame + 16 {
            file.seek(SeekFrom::Start(len - 16))?;
            let mut trailer = [0u8; 16];
            file.read_exact(&mut trailer)?;
            if &trailer[8..] == INDEX_MAGIC {
                let at = u64::from_le_bytes(trailer[..8].try_into().expect("8 bytes"));
                if (first_frame..len - 16).contains(&at) || at == len - 16 {
                    file.seek(SeekFrom::Start(at))?;
                    let mut bytes = vec![0u8; (len - 16 - at) as usize];
                    file.read_exact(&mut bytes)?;
                    index = bincode::serde::decode_from_slice::<Index, _>(&bytes, config())
                        .ok()
                        .map(|(i, _)| i);
                }
            }
        }
        let complete = index.is_some();
        let index = match index {
            Some(i) => i,
            None => Self::rebuild(&mut file, first_frame, len)?,
        };
        Ok(RecordReader {
            file,
            scene_bytes,
            scene,
            index,
            complete,
        })
    }

    /// Walks the frames of a recording without an index.
    fn rebuild(file: &mut BufReader<File>, first: u64, len: u64) -> std::io::Result<Index> {
        let mut index = Index::default();
        let mut at = first;
        let mut expected: Option<u64> = None;
        file.seek(SeekFrom::Start(at))?;
        while at + 4 <= len {
            let mut n = [0u8; 4];
            file.read_exact(&mut n)?;
            let n = u32::from_le_bytes(n) as u64;
            if at + 4 + n > len {
                break; // torn last frame
            }
            let mut bytes = vec![0u8; n as usize];
            file.read_exact(&mut bytes)?;
            let Ok((frame, _)) = bincode::serde::decode_from_slice::<Frame, _>(&bytes, config())
            else {
                break;
            };
            if let Some(e) = expected {
                index.lost += frame.header.sequence.saturating_sub(e);
            }
            expected = Some(frame.header.sequence + 1);
            index
                .frames
                .push((frame.header.step, frame.header.sequence, at));
            at += 4 + n;
        }
        Ok(index)
    }

    pub fn len(&self) -> usize {
        self.index.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.frames.is_empty()
    }

    /// The first frame whose step is at least `step`.
    pub fn position_of_step(&self, step: u64) -> usize {
        self.index.frames.partition_point(|(s, _, _)| *s < step)
    }

    /// Frame `i` of the index.
    pub fn frame(&mut self, i: usize) -> std::io::Result<Frame> {
        let (_, _, at) = self.index.frames[i];
        self.file.seek(SeekFrom::Start(at))?;
        self.next_frame()
    }

    /// The frame after the one read last (sequential reading without seeks).
    pub fn next_frame(&mut self) -> std::io::Result<Frame> {
        let mut n = [0u8; 4];
        self.file.read_exact(&mut n)?;
        let mut bytes = vec![0u8; u32::from_le_bytes(n) as usize];
        self.file.read_exact(&mut bytes)?;
        bincode::serde::decode_from_slice::<Frame, _>(&bytes, config())
            .map(|(f, _)| f)
            .map_err(std::io::Error::other)
    }
}

#[derive(Debug, Clone, Args)]
pub struct RecordArgs {
    /// The recording to write (e.g. run.grec).
    #[arg(short = 'o', long = "output", value_name = "FILE")]
    pub output: PathBuf,
    /// Stop after this many samples (default: until the run ends or Ctrl-C).
    #[arg(short = 'n', long = "count", value_name = "N")]
    pub count: Option<u64>,
    /// Seconds to wait for a simulation to appear (default: until Ctrl-C).
    #[arg(long, value_name = "S", value_parser = crate::args::seconds)]
    pub wait_for_sim: Option<f64>,
    /// Replace FILE if it exists.
    #[arg(long)]
    pub force: bool,
    /// Stop cleanly (index written, file complete) before the file passes this size:
    /// bytes, or with a suffix k, M, G (powers of 1024), e.g. 500M. A 200-particle run
    /// makes about 10 kB per sample.
    #[arg(long, value_name = "SIZE", value_parser = parse_size)]
    pub max_size: Option<u64>,
    /// Record every K-th sample only (by sequence number; the others are not counted lost).
    #[arg(long, value_name = "K", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub stride: u64,
    #[command(flatten)]
    pub bus: ReaderOptions,
}

/// `500M`, `2G`, `4096`: a size in bytes (k, M, G, T are powers of 1024).
fn parse_size(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let (number, unit) = match t.char_indices().find(|(_, c)| c.is_ascii_alphabetic()) {
        Some((i, _)) => t.split_at(i),
        None => (t, ""),
    };
    let factor: u64 = match unit.to_ascii_lowercase().trim_end_matches(['b', 'i']) {
        "" => 1,
        "k" => 1 << 10,
        "m" => 1 << 20,
        "g" => 1 << 30,
        "t" => 1 << 40,
        _ => {
            return Err(format!(
                "`{text}`: the unit must be k, M, G or T (powers of 1024)"
            ))
        }
    };
    let v: f64 = number
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a size, e.g. 500M or 2G"))?;
    let bytes = v * factor as f64;
    if !(4096.0..=1e18).contains(&bytes) {
        return Err(format!(
            "`{text}` is out of range: allowed 4k to 1e18 bytes"
        ));
    }
    Ok(bytes as u64)
}

/// Free bytes for an unprivileged writer on the file system holding `path`.
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs(3) writes into the zeroed struct we own; `c` is NUL-terminated.
    unsafe {
        let mut st: libc::statvfs = std::mem::zeroed();
        (libc::statvfs(c.as_ptr(), &mut st) == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
    }
}

/// Below this much free space the recorder warns (once).
const LOW_FREE_BYTES: u64 = 1 << 30;
/// The recorder stops cleanly while this much is still free (the index and the rest of the
/// system need room too).
const RESERVE_FREE_BYTES: u64 = 32 << 20;

/// Why a recording stopped before its run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cap {
    MaxSize,
    DiskFull,
}

pub fn record(mut args: RecordArgs) -> Result<i32, CliError> {
    args.bus.normalize();
    if args.output.exists() && !args.force {
        return Err(CliError::new(
            EXIT_ERROR,
            format!(
                "{} exists; choose another -o or pass --force",
                args.output.display()
            ),
        ));
    }
    let prefix = bus::resolve_prefix(args.bus.prefix.as_deref());
    let bus = Bus::new("control-cli-record", &prefix)?;
    let wait = args.wait_for_sim.map(crate::args::duration);
    let Some(a) = attach(&bus, wait)? else {
        return Ok(EXIT_INTERRUPTED);
    };
    let io =
        |e: std::io::Error| CliError::new(EXIT_ERROR, format!("cannot write the recording: {e}"));
    let mut writer = RecordWriter::create(&args.output, &a.scene_bytes).map_err(io)?;
    eprintln!(
        "record: `{}` ({} particles, prefix `{prefix}`) to {}",
        a.scene.scene.name,
        a.scene.particles.count,
        args.output.display()
    );
    let mut failure = None;
    let mut capped = None;
    let mut warned_low = false;
    let mut last_space_check: Option<Instant> = None;
    let mut free = free_bytes(&args.output);
    let end = follow_states(&bus, &a, |h, p| {
        if !h.sequence.is_multiple_of(args.stride) {
            writer.skip(h);
            return Ok(true);
        }
        if let Err(e) = writer.encode(h, p) {
            failure = Some(e);
            return Ok(false);
        }
        if args
            .max_size
            .is_some_and(|cap| writer.size_with_encoded() > cap)
        {
            capped = Some(Cap::MaxSize);
            return Ok(false);
        }
        // statvfs costs a system call: look every 100 ms, and stop while the index still fits.
        if last_space_check.is_none_or(|t| t.elapsed() > Duration::from_millis(100)) {
            last_space_check = Some(Instant::now());
            free = free_bytes(&args.output);
        }
        if let Some(bytes) = free {
            if !warned_low && bytes < LOW_FREE_BYTES {
                warned_low = true;
                eprintln!(
                    "record: warning: only {:.1} MB free where {} is written; it stops cleanly \
                     {} MB before the disk is full (--max-size caps the file)",
                    bytes as f64 / 1e6,
                    args.output.display(),
                    RESERVE_FREE_BYTES >> 20
                );
            }
            let frame = writer
                .size_with_encoded()
                .saturating_sub(writer.size_written());
            if bytes < RESERVE_FREE_BYTES + frame {
                capped = Some(Cap::DiskFull);
                return Ok(false);
            }
            free = Some(bytes.saturating_sub(frame));
        }
        if let Err(e) = writer.write_encoded(h) {
            failure = Some(e);
            return Ok(false);
        }
        Ok(args.count.is_none_or(|c| (writer.frames() as u64) < c))
    })?;
    if let Some(e) = failure {
        // A recording that cannot be finished is of no use and would keep the disk full.
        drop(writer);
        let _ = std::fs::remove_file(&args.output);
        return Err(io(e));
    }
    match capped {
        Some(Cap::MaxSize) => eprintln!(
            "record: stopped at the --max-size cap of {} bytes; the recording is complete up to here",
            args.max_size.unwrap_or_default()
        ),
        Some(Cap::DiskFull) => eprintln!(
            "record: stopped: the disk holding {} is nearly full (less than {} MB free); the \
             recording is complete up to here",
            args.output.display(),
            RESERVE_FREE_BYTES >> 20
        ),
        None => {}
    }
    let frames = writer.frames();
    let lost = writer.lost();
    let (path, index) = writer.finish().map_err(io)?;
    let steps = match (index.frames.first(), index.frames.last()) {
        (Some(a), Some(b)) => format!("steps {}..={}", a.0, b.0),
        _ => "no samples".into(),
    };
    if args.bus.json {
        println!(
            "{}",
            serde_json::json!({"file": path, "frames": frames, "lost": lost,
                "first_step": index.frames.first().map(|f| f.0), "last_step": index.frames.last().map(|f| f.0),
                "ended_by": format!("{end:?}").to_lowercase()})
        );
    } else {
        println!(
            "recorded {frames} samples ({steps}), {lost} lost, to {}",
            path.display()
        );
    }
    if lost > 0 {
        eprintln!("record: {lost} samples were lost; run the simulation with --lossless for a complete recording");
    }
    if end == End::Signal {
        eprintln!("record: interrupted; the recording is complete up to here");
    }
    Ok(0)
}

/// The control service of a replay: status, pause, resume and stop work as on a simulation;
/// drive changes are refused (the samples are recorded).
struct ReplayControl {
    // Declared first: the port goes before its service.
    server: iceoryx2::port::server::Server<bus::Ipc, ControlRequest, (), ControlReply, ()>,
    _service: bus::ControlService,
    d0: f64,
    scene_id: u64,
    paused: bool,
    stop: bool,
}

impl ReplayControl {
    fn open(bus: &Bus, scene: &Scene) -> Result<ReplayControl, CliError> {
        let service = bus.control()?;
        let server = service.server_builder().create().map_err(|e| {
            CliError::new(
                EXIT_ERROR,
                format!(
                    "a simulation or another replay already serves on the prefix `{}`: {e:?}",
                    bus.prefix()
                ),
            )
        })?;
        Ok(ReplayControl {
            server,
            _service: service,
            d0: scene.d0(),
            scene_id: scene.id(),
            paused: false,
            stop: false,
        })
    }

    /// Answers every waiting request about the replay at `current`.
    fn serve(&mut self, current: &StepHeader, sent: u64) {
        while let Ok(Some(request)) = self.server.receive() {
            let asked = *request.payload();
            let mut reason = None;
            match Command::from_code(asked.command) {
                Some(Command::Status) => {}
                Some(Command::Pause) => self.paused = true,
                Some(Command::Resume) => self.paused = false,
                Some(Command::Stop) => self.stop = true,
                Some(c) => {
                    reason = Some(format!(
                        "`{}`: a replay publishes recorded samples and cannot change the drive",
                        c.name()
                    ))
                }
                None => reason = Some(format!("unknown command code {}", asked.command)),
            }
            let state = if self.stop {
                RunState::Stopping
            } else if self.paused {
                RunState::Paused
            } else {
                RunState::Running
            };
            let mut reply = ControlReply {
                command: asked.command,
                effective_step: current.step,
                step: current.step,
                state: state as u32,
                frequency: current.frequency,
                amplitude: current.amplitude,
                modulation: current.modulation,
                drive_revision: current.drive_revision,
                particle_count: current.particle_count,
                time: current.time,
                phase: current.phase,
                d0: self.d0,
                time_step: current.time_step,
                scene_id: self.scene_id,
                samples_sent: sent,
                ..ControlReply::default()
            };
            if let Some(r) = reason {
                reply.status = if Command::from_code(asked.command).is_some() {
                    ReplyStatus::Refused as u32
                } else {
                    ReplyStatus::UnknownCommand as u32
                };
                reply.set_reason(&r);
            }
            let _ = request.send_copy(reply);
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    /// A recording written by `control-cli record`.
    pub file: PathBuf,
    /// Speed in simulated seconds per wall second (1: as recorded in simulated time;
    /// 0: as fast as the subscribers take them).
    #[arg(long, default_value_t = 1.0, value_parser = crate::args::rate)]
    pub rate: f64,
    /// Start at the first sample of this step (seeks through the index).
    #[arg(long, value_name = "STEP")]
    pub start: Option<u64>,
    /// Stop after the last sample of this step.
    #[arg(long, value_name = "STEP")]
    pub end: Option<u64>,
    /// Before the first sample, wait for this many states subscribers (an analysis node
    /// started next to the replay then sees every sample).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub wait_for_subscribers: usize,
    /// Drop samples for a subscriber whose queue is full instead of waiting for it.
    #[arg(long)]
    pub lossy: bool,
    /// Print what the recording holds and exit.
    #[arg(long)]
    pub info: bool,
    /// Write the exports (--vtk-every, --gif) of the recording to DIR instead of publishing.
    #[arg(long, value_name = "DIR")]
    pub export_to: Option<PathBuf>,
    #[command(flatten)]
    pub export: ExportArgs,
    #[command(flatten)]
    pub bus: ReaderOptions,
}

pub fn replay(mut args: ReplayArgs) -> Result<i32, CliError> {
    args.bus.normalize();
    let io = |e: std::io::Error| CliError::new(EXIT_ERROR, e.to_string());
    let mut reader = RecordReader::open(&args.file).map_err(io)?;
    let first = args.start.map_or(0, |s| reader.position_of_step(s));
    let last = match args.end {
        Some(e) => reader.index.frames.partition_point(|(s, _, _)| *s <= e),
        None => reader.len(),
    };
    if args.info {
        let f = &reader.index.frames;
        let v = serde_json::json!({
            "file": args.file, "scene": reader.scene.scene.name, "particle_count": reader.scene.particles.count,
            "scene_id": reader.scene.id(), "frames": f.len(), "lost": reader.index.lost,
            "first_step": f.first().map(|x| x.0), "last_step": f.last().map(|x| x.0),
            "complete": reader.complete,
        });
        if args.bus.json {
            println!("{v}");
        } else if let Some(map) = v.as_object() {
            for (k, value) in map {
                println!("{k:<16} {value}");
            }
        }
        return Ok(0);
    }
    if let Some(dir) = &args.export_to {
        if !args.export.any() {
            return Err(CliError::new(
                EXIT_ERROR,
                "--export-to needs --vtk-every K and/or --gif",
            ));
        }
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut exports = Exports::new(&args.export, dir, &reader.scene)?;
        if first < last {
            let mut frame = reader.frame(first).map_err(io)?;
            for i in first..last {
                if i > first {
                    frame = reader.next_frame().map_err(io)?;
                }
                // A recording holds the states service only: no rotation.
                exports.push(&frame.header(), &frame.states(), None)?;
            }
        }
        for file in exports.finish()? {
            println!("{}", file.display());
        }
        return Ok(0);
    }
    if reader.is_empty() {
        eprintln!("replay: {} holds no samples", args.file.display());
    }
    if !args.rate.is_finite() || args.rate < 0.0 {
        return Err(CliError::new(
            EXIT_ERROR,
            "--rate must be 0 (as fast as possible) or positive",
        ));
    }
    let prefix = bus::resolve_prefix(args.bus.prefix.as_deref());
    let n = reader.scene.particles.count as usize;
    let bus = Bus::new("control-cli-replay", &prefix)?;
    bus.cleanup_dead_nodes();
    let mut control = ReplayControl::open(&bus, &reader.scene)?;
    let states = bus.states(n)?;
    let publisher = bus.states_publisher(&states, n, !args.lossy).map_err(|e| {
        CliError::new(
            EXIT_ERROR,
            format!("{e} (a simulation or another replay publishes on this prefix?)"),
        )
    })?;
    // The scene in both forms, as a simulation publishes it: bincode for the Rust nodes,
    // JSON for subscribers without bincode (Python).
    let scene_service = bus.scene()?;
    let scene_publisher = sim_node::node::publish_bytes(
        &bus,
        &scene_service,
        bus::names::SCENE,
        &reader.scene_bytes,
    )?;
    let scene_json_service = bus.scene_json()?;
    let scene_json_publisher = sim_node::node::publish_bytes(
        &bus,
        &scene_json_service,
        bus::names::SCENE_JSON,
        &sim_node::node::scene_json::scene_json(&reader.scene),
    )?;
    let wake = bus.wake()?;
    let notifier = wake
        .notifier_builder()
        .default_event_id(events::SAMPLES)
        .create()
        .map_err(|e| CliError::new(EXIT_ERROR, bus.port_err(bus::names::WAKE, e).to_string()))?;
    eprintln!(
        "replay: `{}` ({n} particles), frames {first}..{last} of {}, prefix `{prefix}`, rate {}",
        reader.scene.scene.name,
        reader.len(),
        if args.rate == 0.0 {
            "max".to_string()
        } else {
            format!("{}x", args.rate)
        }
    );
    let update = || {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = scene_publisher.update_connections();
        let _ = scene_json_publisher.update_connections();
    };
    let mut current = if first < last {
        reader.frame(first).map_err(io)?.header()
    } else {
        StepHeader::default()
    };
    let mut sent = 0u64;
    {
        use iceoryx2::prelude::PortFactory;
        let waiting_since = Instant::now();
        let mut announced = false;
        while states.dynamic_config().number_of_subscribers() < args.wait_for_subscribers {
            // A replay that waits in silence looks hung: say what it waits for, once, after
            // the moment a subscriber started beside it needs to attach.
            if !announced && waiting_since.elapsed() > Duration::from_millis(500) {
                announced = true;
                eprintln!(
                    "replay: waiting for {} states subscriber(s) on prefix `{prefix}` (now {}); \
                     start one (analysis-node, control-cli view, topic echo states) or pass \
                     --wait-for-subscribers 0",
                    args.wait_for_subscribers,
                    states.dynamic_config().number_of_subscribers()
                );
            }
            update();
            control.serve(&current, sent);
            if control.stop {
                return Ok(0);
            }
            if bus.node().wait(Duration::from_millis(1)).is_err() {
                return Ok(EXIT_INTERRUPTED);
            }
        }
    }
    let mut started = Instant::now();
    let mut t0 = None;
    let mut last_housekeeping = Instant::now();
    let mut interrupted = false;
    if first < last {
        // Seek once, then read on.
        let mut frame = reader.frame(first).map_err(io)?;
        for i in first..last {
            if i > first {
                frame = reader.next_frame().map_err(io)?;
            }
            let header = frame.header();
            if args.rate > 0.0 {
                let t0 = *t0.get_or_insert(header.time);
                let due = crate::args::duration((header.time - t0) / args.rate);
                while started.elapsed() < due {
                    // The clock runs on between the test and here: never below zero.
                    let left = due.saturating_sub(started.elapsed());
                    if bus.node().wait(left.min(Duration::from_millis(1))).is_err() {
                        interrupted = true;
                        break;
                    }
                    update();
                    control.serve(&current, sent);
                    if control.paused || control.stop {
                        break;
                    }
                }
            }
            if interrupted || control.stop {
                break;
            }
            if control.paused {
                // Paused: serve until resumed, then send this frame; the clock of --rate
                // stops meanwhile.
                let paused_at = Instant::now();
                while control.paused && !control.stop {
                    control.serve(&current, sent);
                    update();
                    if bus.node().wait(Duration::from_millis(1)).is_err() {
                        interrupted = true;
                        break;
                    }
                }
                started += paused_at.elapsed();
                if interrupted || control.stop {
                    break;
                }
            }
            let count = frame.particles.len();
            let mut sample = publisher.loan_slice_uninit(count).map_err(|e| {
                CliError::new(EXIT_ERROR, bus.port_err(bus::names::STATES, e).to_string())
            })?;
            *sample.user_header_mut() = header;
            let sample = sample.write_from_fn(|k| frame.state(k));
            if let Err(e) = sample.send() {
                if bus.termination_requested() {
                    interrupted = true;
                    break;
                }
                return Err(CliError::new(
                    EXIT_ERROR,
                    bus.port_err(bus::names::STATES, e).to_string(),
                ));
            }
            sent += 1;
            current = header;
            if last_housekeeping.elapsed() >= Duration::from_millis(1) {
                last_housekeeping = Instant::now();
                let _ = notifier.notify();
                update();
                control.serve(&current, sent);
                bus.cleanup_if_a_receiver_died();
                if bus.termination_requested() {
                    interrupted = true;
                    break;
                }
            }
        }
    }
    control.stop = true;
    control.serve(&current, sent);
    let _ = notifier.notify();
    let _ = notifier.notify_with_custom_event_id(events::END_OF_RUN);
    // A subscriber learns of a publisher's connection on its own next receive; one that has
    // not looked since the first sample would lose the queue if the publisher vanished now.
    // Stay a moment (subscribers that leave end it early).
    {
        use iceoryx2::prelude::PortFactory;
        let lingering = Instant::now();
        while lingering.elapsed() < Duration::from_millis(300)
            && states.dynamic_config().number_of_subscribers() > 0
        {
            if bus.node().wait(Duration::from_millis(10)).is_err() {
                break;
            }
        }
    }
    eprintln!(
        "replay: sent {sent} samples in {:.2} s{}",
        started.elapsed().as_secs_f64(),
        if interrupted { " (interrupted)" } else { "" }
    );
    Ok(if interrupted { EXIT_INTERRUPTED } else { 0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        Scene::parse(
            "[particles]\ncount = 3\n[container]\nwidth_d0 = 10\nsides = \"periodic\"\n[plate]\nfrequency_hz = 50\namplitude_d0 = 0.5\n[contact]\nstiffness_per_s2 = 5e6\nnormal_damping_per_s = 500\n[run]\nintegrator = \"verlet\"\nsteps_per_cycle = 10\n",
            "rec-test",
            &[],
        )
        .unwrap()
    }

    fn sample(step: u64, sequence: u64) -> (StepHeader, Vec<ParticleState>) {
        let h = StepHeader {
            step,
            sequence,
            time: step as f64 * 1e-3 + 1e-17,
            phase: 0.1 * step as f64,
            particle_count: 3,
            ..Default::default()
        };
        let s = (0..3)
            .map(|i| ParticleState {
                x: i as f64 / 3.0,
                y: std::f64::consts::PI * step as f64,
                vx: -1e-300,
                vy: f64::MIN_POSITIVE,
                x_unwrapped: 1.0 / 7.0,
                diameter: 1e-3,
            })
            .collect();
        (h, s)
    }

    fn path(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("rec-test-{}-{tag}.grec", std::process::id()))
    }

    #[test]
    fn frames_round_trip_bit_for_bit_and_seek_by_step() {
        let scene = scene();
        let p = path("round");
        let mut w = RecordWriter::create(&p, &scene.to_bytes()).unwrap();
        // A gap: sequence 3 is missing.
        for (step, seq) in [(0, 0), (2, 1), (4, 2), (8, 4), (10, 5)] {
            let (h, s) = sample(step, seq);
            w.push(&h, &s).unwrap();
        }
        w.finish().unwrap();
        let mut r = RecordReader::open(&p).unwrap();
        assert!(r.complete);
        assert_eq!(r.scene, scene);
        assert_eq!(r.len(), 5);
        assert_eq!(r.index.lost, 1);
        let i = r.position_of_step(5);
        assert_eq!(i, 3);
        let f = r.frame(i).unwrap();
        let (h, s) = sample(8, 4);
        assert_eq!(f.header(), h);
        assert_eq!(f.states(), s);
        assert_eq!(r.next_frame().unwrap().header().step, 10);
        assert_eq!(r.frame(0).unwrap().header().step, 0);
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn frames_are_written_as_bincode_writes_a_frame() {
        let scene = scene();
        let p = path("bincode");
        let mut w = RecordWriter::create(&p, &scene.to_bytes()).unwrap();
        let (h, s) = sample(3, 3);
        w.push(&h, &s).unwrap();
        let written = w.buffer.clone();
        w.finish().unwrap();
        let expected = bincode::serde::encode_to_vec(Frame::from_sample(&h, &s), config()).unwrap();
        assert_eq!(written, expected);
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn a_recording_cut_short_is_read_without_its_index() {
        let scene = scene();
        let p = path("cut");
        let mut w = RecordWriter::create(&p, &scene.to_bytes()).unwrap();
        for step in 0..6 {
            let (h, s) = sample(step, step);
            w.push(&h, &s).unwrap();
        }
        w.finish().unwrap();
        // Drop the trailer, the index and half of the last frame.
        let bytes = std::fs::read(&p).unwrap();
        let full = RecordReader::open(&p).unwrap();
        let last_at = full.index.frames[5].2 as usize;
        std::fs::write(&p, &bytes[..last_at + 20]).unwrap();
        let mut r = RecordReader::open(&p).unwrap();
        assert!(!r.complete);
        assert_eq!(r.len(), 5);
        assert_eq!(r.frame(4).unwrap().header().step, 4);
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn not_a_recording_is_refused() {
        let p = path("bad");
        std::fs::write(&p, b"hello world, not a recording").unwrap();
        let e = RecordReader::open(&p).err().unwrap();
        assert!(e.to_string().contains("not a readable recording"), "{e}");
        let _ = std::fs::remove_file(&p);
    }
}
