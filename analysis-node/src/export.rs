//! Exports of a run for other tools, pure Rust: VTK PolyData (`.vtp`, one file per frame) with
//! a `.pvd` time series that ParaView opens as one animated data set, and an animated GIF.
//!
//! Units follow the LAMMPS dump of `control-cli run --dump-every` (for OVITO): positions and
//! radii in mm, velocities in mm/s, time in s, so the three exports show the same numbers.
//! A run with rotation adds each disk's angular velocity ω (rad/s) and angle θ (rad): dump
//! columns `omegaz` and `theta`, VTK point arrays `omega` and `angle`. Without rotation the
//! files are those of the paper's model, byte for byte.
//!
//! A run (headless, a recording, a live subscriber) drives them the same way:
//!
//! ```no_run
//! # use analysis_node::export::{ExportArgs, Exports};
//! # fn demo(scene: &msgs::Scene, samples: &[(msgs::StepHeader, Vec<msgs::ParticleState>)]) -> Result<(), analysis_node::export::ExportError> {
//! let args = ExportArgs { vtk_every: Some(100), gif: true, ..ExportArgs::default() };
//! let mut exports = Exports::new(&args, std::path::Path::new("out/run"), scene)?;
//! for (header, states) in samples {
//!     // A scene with rotation passes each disk's ω and θ (docs/model.md §9) instead of None.
//!     exports.push(header, states, None)?;
//! }
//! exports.finish()?;
//! # Ok(()) }
//! ```

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use msgs::scene::Sides;
use msgs::{ParticleState, RotationState, Scene, StepHeader};

/// What stops an export: an option out of range (refused before anything is written) or a
/// file that cannot be created or written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{0}")]
    Invalid(&'static str),
    #[error("cannot {what} {}", path.display())]
    File {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl ExportError {
    fn file(
        what: &'static str,
        path: &Path,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> ExportError {
        ExportError::File {
            what,
            path: path.to_path_buf(),
            source: Box::new(source),
        }
    }
}

type Result<T, E = ExportError> = std::result::Result<T, E>;

/// The command-line flags of the exports (flatten them into a command's arguments; the
/// `clap` derive comes with the `node` feature).
#[derive(Debug, Clone, Default)]
#[cfg_attr(feature = "node", derive(clap::Args))]
pub struct ExportArgs {
    /// Write DIR/dump.lammpstrj every K steps from step 0 (LAMMPS `dump custom` for OVITO, mm
    /// and mm/s, with image flags for the unwrapped x).
    #[cfg_attr(feature = "node", arg(long, value_name = "K"))]
    pub dump_every: Option<u64>,
    /// Write DIR/vtk/frame-STEP.vtp every K steps and DIR/vtk/run.pvd (ParaView time series).
    #[cfg_attr(feature = "node", arg(long, value_name = "K"))]
    pub vtk_every: Option<u64>,
    /// VTK: per-particle arrays in the inline binary format (smaller at large N) instead of text.
    #[cfg_attr(feature = "node", arg(long))]
    pub vtk_binary: bool,
    /// Write an animated GIF of the run to DIR/run.gif.
    #[cfg_attr(feature = "node", arg(long))]
    pub gif: bool,
    /// GIF: one frame every K steps (default: 8 frames per drive cycle).
    #[cfg_attr(feature = "node", arg(long, value_name = "K"))]
    pub gif_every: Option<u64>,
    /// GIF: image width in pixels (the height follows the bed).
    #[cfg_attr(feature = "node", arg(long, value_name = "PX", default_value_t = 400))]
    pub gif_width: u32,
    /// GIF: frames per second when played.
    #[cfg_attr(feature = "node", arg(long, value_name = "FPS", default_value_t = 20))]
    pub gif_fps: u32,
}

impl ExportArgs {
    /// Whether any export was asked for.
    pub fn any(&self) -> bool {
        self.dump_every.is_some() || self.vtk_every.is_some() || self.gif
    }

    /// The same flags as command-line arguments, for a child process that takes them too
    /// (`launch` hands them to `analysis-node`).
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut opt = |name: &str, v: Option<String>| {
            if let Some(v) = v {
                a.push(format!("--{name}"));
                a.push(v);
            }
        };
        opt("dump-every", self.dump_every.map(|k| k.to_string()));
        opt("vtk-every", self.vtk_every.map(|k| k.to_string()));
        opt("gif-every", self.gif_every.map(|k| k.to_string()));
        if self.gif {
            opt("gif-width", Some(self.gif_width.to_string()));
            opt("gif-fps", Some(self.gif_fps.to_string()));
            a.push("--gif".into());
        }
        if self.vtk_binary {
            a.push("--vtk-binary".into());
        }
        a
    }
}

/// Every export asked for by [`ExportArgs`], fed one sample at a time.
pub struct Exports {
    dump: Option<(u64, LammpsDump)>,
    vtk: Option<(u64, VtkSeries)>,
    gif: Option<(u64, GifWriter)>,
}

impl std::fmt::Debug for Exports {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Exports")
            .field("vtk", &self.vtk.as_ref().map(|(k, v)| (k, v.frames())))
            .field("gif", &self.gif.as_ref().map(|(k, g)| (k, g.frames())))
            .finish()
    }
}

impl Exports {
    /// Creates the exports `args` asks for under `out` (nothing when it asks for none).
    pub fn new(args: &ExportArgs, out: &Path, scene: &Scene) -> Result<Exports> {
        Exports::open(args, out, scene, None)
    }

    /// [`Exports::new`] for a run resumed from a checkpoint: the dump keeps the first
    /// `dump_len` bytes a checkpoint recorded ([`Exports::durable_dump_len`]) and goes on from
    /// there. A VTK series or a GIF cannot be resumed (refused).
    pub fn resume(args: &ExportArgs, out: &Path, scene: &Scene, dump_len: u64) -> Result<Exports> {
        if args.vtk_every.is_some() || args.gif {
            return Err(ExportError::Invalid(
                "a VTK series or a GIF cannot be resumed from a checkpoint; drop --vtk-every and --gif",
            ));
        }
        Exports::open(args, out, scene, Some(dump_len))
    }

    fn open(
        args: &ExportArgs,
        out: &Path,
        scene: &Scene,
        dump_len: Option<u64>,
    ) -> Result<Exports> {
        let dump = match args.dump_every {
            Some(0) => return Err(ExportError::Invalid("--dump-every must be at least 1")),
            Some(k) => {
                std::fs::create_dir_all(out).map_err(|e| ExportError::file("create", out, e))?;
                let path = out.join("dump.lammpstrj");
                Some((k, LammpsDump::open_at(&path, scene, dump_len)?))
            }
            None => None,
        };
        let vtk = match args.vtk_every {
            Some(0) => return Err(ExportError::Invalid("--vtk-every must be at least 1")),
            Some(k) => Some((
                k,
                VtkSeries::create(&out.join("vtk"), "frame")?
                    .binary(args.vtk_binary)
                    .with_boundary(BoundaryGeometry::of(scene)),
            )),
            None => None,
        };
        let gif = if args.gif {
            let every = match args.gif_every {
                Some(0) => return Err(ExportError::Invalid("--gif-every must be at least 1")),
                Some(k) => k,
                None => (scene.run.steps_per_cycle / 8).max(1),
            };
            let options = GifOptions {
                width: args.gif_width,
                fps: args.gif_fps,
            };
            Some((
                every,
                GifWriter::create(&out.join("run.gif"), scene, options)?,
            ))
        } else {
            None
        };
        Ok(Exports { dump, vtk, gif })
    }

    /// Bytes of the dump written so far, flushed and synced to the disk (0 without a dump):
    /// what a checkpoint records, so that a resumed run cuts the dump back to it.
    pub fn durable_dump_len(&mut self) -> Result<u64> {
        match self.dump.as_mut() {
            Some((_, d)) => d.durable_len(),
            None => Ok(0),
        }
    }

    /// Whether [`Exports::push`] writes a frame of step `step` (and so reads its states and
    /// rotations).
    pub fn needs_particles(&self, step: u64) -> bool {
        self.dump.as_ref().is_some_and(|(k, _)| is_frame(*k, step))
            || self.vtk.as_ref().is_some_and(|(k, _)| is_frame(*k, step))
            || self.gif.as_ref().is_some_and(|(k, _)| is_frame(*k, step))
    }

    /// Writes the sample to every export whose interval it falls on. `rotation` holds each
    /// disk's ω and θ in id order for a scene with rotation (read only on a frame's step, so
    /// a caller may pass stale or no rotations on other steps), `None` without rotation.
    pub fn push(
        &mut self,
        header: &StepHeader,
        states: &[ParticleState],
        rotation: Option<&[RotationState]>,
    ) -> Result<()> {
        if let Some((k, d)) = self.dump.as_mut() {
            if is_frame(*k, header.step) {
                d.frame_rotating(header.step, states, rotation)?;
            }
        }
        if let Some((k, v)) = self.vtk.as_mut() {
            if is_frame(*k, header.step) {
                v.frame_rotating(header, states, rotation)?;
            }
        }
        if let Some((k, g)) = self.gif.as_mut() {
            if is_frame(*k, header.step) {
                g.frame(header, states)?;
            }
        }
        Ok(())
    }

    /// Writes the `.pvd` index and closes the GIF; returns the files written.
    pub fn finish(self) -> Result<Vec<PathBuf>> {
        let mut files = Vec::new();
        if let Some((_, d)) = self.dump {
            files.push(d.finish()?);
        }
        if let Some((_, v)) = self.vtk {
            files.push(v.finish()?);
        }
        if let Some((_, g)) = self.gif {
            files.push(g.finish()?);
        }
        Ok(files)
    }
}

/// LAMMPS `dump custom` text: `id type x y z ix iy iz vx vy vz radius`, z = 0, in mm and
/// mm/s. x is in the box; `ix` counts the periodic images crossed (x + ix·L is the unwrapped
/// position), which OVITO's "Unwrap trajectories" and displacement analyses read. A frame
/// with rotation adds `omegaz` (rad/s, LAMMPS's name for ω about z) and `theta` (rad):
/// OVITO reads columns by their names, so the extra ones never shift the others.
pub struct LammpsDump {
    out: BufWriter<File>,
    path: PathBuf,
    /// L, m.
    width: f64,
    periodic: bool,
}

impl LammpsDump {
    pub fn create(path: &Path, scene: &Scene) -> Result<LammpsDump> {
        LammpsDump::open_at(path, scene, None)
    }

    /// A new dump, or with `keep` the first `keep` bytes of the one at `path` (what a
    /// checkpoint recorded) to append to.
    pub fn open_at(path: &Path, scene: &Scene, keep: Option<u64>) -> Result<LammpsDump> {
        use std::io::Seek;
        let file = match keep {
            None => File::create(path),
            Some(len) => std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .and_then(|mut f| {
                    f.set_len(len)?;
                    f.seek(std::io::SeekFrom::End(0))?;
                    Ok(f)
                }),
        }
        .map_err(|e| ExportError::file("create", path, e))?;
        Ok(LammpsDump {
            out: BufWriter::new(file),
            path: path.to_path_buf(),
            width: scene.width(),
            periodic: scene.container.sides == Sides::Periodic,
        })
    }

    /// Appends the frame of step `step`.
    pub fn frame(&mut self, step: u64, states: &[ParticleState]) -> Result<()> {
        self.frame_rotating(step, states, None)
    }

    /// Appends the frame of step `step`, with each disk's ω and θ if `rotation` is given
    /// (as many as `states`).
    pub fn frame_rotating(
        &mut self,
        step: u64,
        states: &[ParticleState],
        rotation: Option<&[RotationState]>,
    ) -> Result<()> {
        check_rotation(states, rotation)?;
        self.write_frame(step, states, rotation)
            .map_err(|e| ExportError::file("write", &self.path, e))
    }

    fn write_frame(
        &mut self,
        step: u64,
        states: &[ParticleState],
        rotation: Option<&[RotationState]>,
    ) -> std::io::Result<()> {
        let mm = 1e3;
        let width = self.width * mm;
        let (lo, hi) = states.iter().fold((0.0f64, 0.0f64), |(lo, hi), p| {
            (
                lo.min(p.y * mm - p.diameter * mm),
                hi.max(p.y * mm + p.diameter * mm),
            )
        });
        let xb = if self.periodic { "pp" } else { "ff" };
        let o = &mut self.out;
        writeln!(
            o,
            "ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{}",
            states.len()
        )?;
        writeln!(
            o,
            "ITEM: BOX BOUNDS {xb} ff pp\n0 {width}\n{lo} {hi}\n-0.5 0.5"
        )?;
        let extra = if rotation.is_some() {
            " omegaz theta"
        } else {
            ""
        };
        writeln!(
            o,
            "ITEM: ATOMS id type x y z ix iy iz vx vy vz radius{extra}"
        )?;
        let box_width = self.width;
        for (i, p) in states.iter().enumerate() {
            let image = ((p.x_unwrapped - p.x) / box_width).round() as i64;
            write!(
                o,
                "{} 1 {} {} 0 {image} 0 0 {} {} 0 {}",
                i + 1,
                p.x * mm,
                p.y * mm,
                p.vx * mm,
                p.vy * mm,
                p.diameter * mm / 2.0
            )?;
            match rotation {
                Some(r) => writeln!(o, " {} {}", r[i].omega, r[i].angle)?,
                None => writeln!(o)?,
            }
        }
        Ok(())
    }

    /// Bytes written so far, flushed and synced.
    pub fn durable_len(&mut self) -> Result<u64> {
        use std::io::Seek;
        let written = self.out.flush().and_then(|()| {
            let f = self.out.get_mut();
            f.sync_data()?;
            f.stream_position()
        });
        written.map_err(|e| ExportError::file("write", &self.path, e))
    }

    /// Flushes the file; returns its path.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.out
            .flush()
            .map_err(|e| ExportError::file("write", &self.path, e))?;
        Ok(self.path)
    }
}

/// A rotation for every disk or none: refused before a line of the frame is written.
fn check_rotation(states: &[ParticleState], rotation: Option<&[RotationState]>) -> Result<()> {
    match rotation {
        Some(r) if r.len() != states.len() => Err(ExportError::Invalid(
            "a frame needs one rotation per particle (the rotation and states samples are of different steps or scenes)",
        )),
        _ => Ok(()),
    }
}

/// Whether an export written every `every` steps takes a frame of step `step`.
fn is_frame(every: u64, step: u64) -> bool {
    step.checked_rem(every) == Some(0)
}

const MM: f64 = 1e3;

/// A `.vtp` file per frame plus the `.pvd` collection that lists them with their times.
#[derive(Debug)]
pub struct VtkSeries {
    dir: PathBuf,
    stem: String,
    binary: bool,
    /// The plate and walls, written beside each frame (see [`write_boundary_vtp`]).
    boundary: Option<BoundaryGeometry>,
    /// (time in s, file name relative to `dir`, part: 0 particles, 1 boundaries).
    entries: Vec<(f64, String, u32)>,
}

impl VtkSeries {
    /// Files go to `dir` (created): `STEM-STEP.vtp`, and `run.pvd` on [`VtkSeries::finish`].
    pub fn create(dir: &Path, stem: &str) -> Result<VtkSeries> {
        std::fs::create_dir_all(dir).map_err(|e| ExportError::file("create", dir, e))?;
        Ok(VtkSeries {
            dir: dir.to_path_buf(),
            stem: stem.to_string(),
            binary: false,
            boundary: None,
            entries: Vec::new(),
        })
    }

    /// Also writes the plate and walls of every frame, as `boundary-STEP.vtp`, part 1 of the
    /// same time step in `run.pvd`: ParaView then shows them moving with the bed.
    pub fn with_boundary(mut self, geometry: BoundaryGeometry) -> VtkSeries {
        self.boundary = Some(geometry);
        self
    }

    /// Writes the per-particle arrays in VTK's inline binary format ([`write_vtp_binary`]).
    pub fn binary(mut self, binary: bool) -> VtkSeries {
        self.binary = binary;
        self
    }

    pub fn frames(&self) -> usize {
        self.entries.len()
    }

    /// Writes one frame; returns its path.
    pub fn frame(&mut self, header: &StepHeader, states: &[ParticleState]) -> Result<PathBuf> {
        self.frame_rotating(header, states, None)
    }

    /// Writes one frame, with each disk's ω and θ if `rotation` is given; returns its path.
    pub fn frame_rotating(
        &mut self,
        header: &StepHeader,
        states: &[ParticleState],
        rotation: Option<&[RotationState]>,
    ) -> Result<PathBuf> {
        check_rotation(states, rotation)?;
        let name = format!("{}-{:09}.vtp", self.stem, header.step);
        let path = self.dir.join(&name);
        let file = File::create(&path).map_err(|e| ExportError::file("create", &path, e))?;
        let mut w = BufWriter::new(file);
        let written = if self.binary {
            write_vtp_binary(&mut w, header, states, rotation)
        } else {
            write_vtp(&mut w, header, states, rotation)
        };
        written
            .and_then(|_| w.flush())
            .map_err(|e| ExportError::file("write", &path, e))?;
        self.entries.push((header.time, name, 0));
        if let Some(geometry) = self.boundary {
            let name = format!("boundary-{:09}.vtp", header.step);
            let path = self.dir.join(&name);
            let file = File::create(&path).map_err(|e| ExportError::file("create", &path, e))?;
            let mut w = BufWriter::new(file);
            write_boundary_vtp(&mut w, header, &geometry)
                .and_then(|_| w.flush())
                .map_err(|e| ExportError::file("write", &path, e))?;
            self.entries.push((header.time, name, 1));
        }
        Ok(path)
    }

    /// Writes `run.pvd`; returns its path.
    pub fn finish(self) -> Result<PathBuf> {
        let path = self.dir.join("run.pvd");
        let mut text = String::from(
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <Collection>\n",
        );
        for (time, file, part) in &self.entries {
            text.push_str(&format!(
                "    <DataSet timestep=\"{time}\" group=\"\" part=\"{part}\" file=\"{file}\"/>\n"
            ));
        }
        text.push_str("  </Collection>\n</VTKFile>\n");
        std::fs::write(&path, text).map_err(|e| ExportError::file("write", &path, e))?;
        Ok(path)
    }
}

/// Points along the plate's line in a boundary file: enough for A(x)'s one cosine period.
const PLATE_POINTS: usize = 65;

/// What a boundary file draws, from the scene: the plate always, side walls and a lid if the
/// scene has them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryGeometry {
    /// L, m.
    pub width: f64,
    pub walls: bool,
    /// Lid height, m, if the scene has a lid.
    pub lid: Option<f64>,
    /// How high the walls are drawn, m: the lid, or the initial bed's height plus room to fly.
    pub top: f64,
}

impl BoundaryGeometry {
    pub fn of(scene: &Scene) -> BoundaryGeometry {
        let d0 = scene.d0();
        let lid = scene.container.lid_height_d0.map(|h| h * d0);
        let rows = (scene.particles.count as f64 / scene.container.width_d0.max(1.0)).ceil();
        let amplitude = scene.amplitude() * (1.0 + scene.plate.modulation.abs());
        BoundaryGeometry {
            width: scene.width(),
            walls: scene.container.sides == Sides::Walls,
            lid,
            top: lid.unwrap_or((rows * 1.6 + 6.0) * d0 + 2.0 * amplitude),
        }
    }
}

/// The boundaries of one frame as VTK XML PolyData lines, in mm: the plate's line
/// z0(x) = A(x) sin φ across the box (point data `velocity`: the plate's, mm/s), each side
/// wall from the plate to the top, the lid. Cell data `boundary`: 0 plate, 1 left wall,
/// 2 right wall, 3 lid. The disks touch these lines at half a d0 from them (the virtual
/// particle of docs/model.md §2).
pub fn write_boundary_vtp(
    w: &mut impl Write,
    header: &StepHeader,
    geometry: &BoundaryGeometry,
) -> std::io::Result<()> {
    let l = geometry.width;
    let omega_cos = std::f64::consts::TAU * header.frequency * header.phase.cos();
    let amplitude = |x: f64| {
        header.amplitude * (1.0 - header.modulation * (std::f64::consts::TAU * x / l).cos())
    };
    // (x, y, vy) in m and m/s, and the lines as (first point, points, kind).
    let mut points: Vec<(f64, f64, f64)> = (0..PLATE_POINTS)
        .map(|k| {
            let x = l * k as f64 / (PLATE_POINTS - 1) as f64;
            (x, header.plate_height(x, l), amplitude(x) * omega_cos)
        })
        .collect();
    let mut lines = vec![(0usize, PLATE_POINTS, 0u8)];
    if geometry.walls {
        for (kind, x) in [(1u8, 0.0), (2u8, l)] {
            lines.push((points.len(), 2, kind));
            points.push((x, header.plate_height(x, l), 0.0));
            points.push((x, geometry.top, 0.0));
        }
    }
    if let Some(h) = geometry.lid {
        lines.push((points.len(), 2, 3));
        points.push((0.0, h, 0.0));
        points.push((l, h, 0.0));
    }
    writeln!(w, "<?xml version=\"1.0\"?>")?;
    writeln!(
        w,
        "<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">"
    )?;
    writeln!(w, "  <PolyData>")?;
    writeln!(
        w,
        "    <Piece NumberOfPoints=\"{}\" NumberOfVerts=\"0\" NumberOfLines=\"{}\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">",
        points.len(),
        lines.len()
    )?;
    writeln!(w, "      <PointData Vectors=\"velocity\">")?;
    writeln!(
        w,
        "        <DataArray type=\"Float64\" Name=\"velocity\" NumberOfComponents=\"3\" format=\"ascii\">"
    )?;
    for (_, _, vy) in &points {
        writeln!(w, "          0 {} 0", vy * MM)?;
    }
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </PointData>")?;
    writeln!(w, "      <CellData Scalars=\"boundary\">")?;
    writeln!(
        w,
        "        <DataArray type=\"Int32\" Name=\"boundary\" format=\"ascii\">"
    )?;
    for (_, _, kind) in &lines {
        writeln!(w, "          {kind}")?;
    }
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </CellData>")?;
    writeln!(w, "      <Points>")?;
    writeln!(
        w,
        "        <DataArray type=\"Float64\" Name=\"position\" NumberOfComponents=\"3\" format=\"ascii\">"
    )?;
    for (x, y, _) in &points {
        writeln!(w, "          {} {} 0", x * MM, y * MM)?;
    }
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </Points>")?;
    writeln!(w, "      <Lines>")?;
    writeln!(
        w,
        "        <DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">"
    )?;
    write_range(w, 0..points.len(), "          ")?;
    writeln!(w, "        </DataArray>")?;
    writeln!(
        w,
        "        <DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">"
    )?;
    for (first, count, _) in &lines {
        writeln!(w, "          {}", first + count)?;
    }
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </Lines>")?;
    writeln!(w, "    </Piece>")?;
    writeln!(w, "  </PolyData>")?;
    writeln!(w, "</VTKFile>")
}

/// One frame as VTK XML PolyData (ASCII): the disk centres as points and vertices, point data
/// `velocity` (mm/s, 3 components), `radius` (mm) and `id`, with rotation also `omega`
/// (rad/s) and `angle` (rad); field data with the time, step, phase and drive. In ParaView:
/// Glyph filter, sphere or 2D disk, scale by `radius`.
pub fn write_vtp(
    w: &mut impl Write,
    header: &StepHeader,
    states: &[ParticleState],
    rotation: Option<&[RotationState]>,
) -> std::io::Result<()> {
    let n = states.len();
    writeln!(w, "<?xml version=\"1.0\"?>")?;
    writeln!(
        w,
        "<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">"
    )?;
    writeln!(w, "  <PolyData>")?;
    writeln!(w, "    <FieldData>")?;
    for (name, kind, value) in [
        ("TIME", "Float64", header.time.to_string()),
        ("STEP", "Int64", header.step.to_string()),
        ("CYCLE", "Int64", header.cycle.to_string()),
        ("PHASE", "Float64", header.phase.to_string()),
        ("FREQUENCY_HZ", "Float64", header.frequency.to_string()),
        (
            "AMPLITUDE_MM",
            "Float64",
            (header.amplitude * MM).to_string(),
        ),
        ("MODULATION", "Float64", header.modulation.to_string()),
    ] {
        writeln!(
            w,
            "      <DataArray type=\"{kind}\" Name=\"{name}\" NumberOfTuples=\"1\" format=\"ascii\">{value}</DataArray>"
        )?;
    }
    writeln!(w, "    </FieldData>")?;
    writeln!(
        w,
        "    <Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">"
    )?;
    writeln!(
        w,
        "      <PointData Vectors=\"velocity\" Scalars=\"radius\">"
    )?;
    writeln!(
        w,
        "        <DataArray type=\"Float64\" Name=\"velocity\" NumberOfComponents=\"3\" format=\"ascii\">"
    )?;
    for p in states {
        writeln!(w, "          {} {} 0", p.vx * MM, p.vy * MM)?;
    }
    writeln!(w, "        </DataArray>")?;
    writeln!(
        w,
        "        <DataArray type=\"Float64\" Name=\"radius\" format=\"ascii\">"
    )?;
    for p in states {
        writeln!(w, "          {}", p.diameter * MM / 2.0)?;
    }
    writeln!(w, "        </DataArray>")?;
    writeln!(
        w,
        "        <DataArray type=\"Int64\" Name=\"id\" format=\"ascii\">"
    )?;
    write_range(w, 0..n, "          ")?;
    writeln!(w, "        </DataArray>")?;
    if let Some(r) = rotation {
        ascii_scalars(w, "omega", r.iter().map(|r| r.omega))?;
        ascii_scalars(w, "angle", r.iter().map(|r| r.angle))?;
    }
    writeln!(w, "      </PointData>")?;
    writeln!(w, "      <Points>")?;
    writeln!(
        w,
        "        <DataArray type=\"Float64\" Name=\"position\" NumberOfComponents=\"3\" format=\"ascii\">"
    )?;
    for p in states {
        writeln!(w, "          {} {} 0", p.x * MM, p.y * MM)?;
    }
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </Points>")?;
    writeln!(w, "      <Verts>")?;
    writeln!(
        w,
        "        <DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">"
    )?;
    write_range(w, 0..n, "          ")?;
    writeln!(w, "        </DataArray>")?;
    writeln!(
        w,
        "        <DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">"
    )?;
    write_range(w, 1..n + 1, "          ")?;
    writeln!(w, "        </DataArray>")?;
    writeln!(w, "      </Verts>")?;
    writeln!(w, "    </Piece>")?;
    writeln!(w, "  </PolyData>")?;
    writeln!(w, "</VTKFile>")
}

/// One Float64 point array of one component, as text.
fn ascii_scalars(
    w: &mut impl Write,
    name: &str,
    values: impl Iterator<Item = f64>,
) -> std::io::Result<()> {
    writeln!(
        w,
        "        <DataArray type=\"Float64\" Name=\"{name}\" format=\"ascii\">"
    )?;
    for v in values {
        writeln!(w, "          {v}")?;
    }
    writeln!(w, "        </DataArray>")
}

fn write_range(
    w: &mut impl Write,
    range: std::ops::Range<usize>,
    indent: &str,
) -> std::io::Result<()> {
    let items: Vec<usize> = range.collect();
    for chunk in items.chunks(16) {
        let line: Vec<String> = chunk.iter().map(|i| i.to_string()).collect();
        writeln!(w, "{indent}{}", line.join(" "))?;
    }
    Ok(())
}

/// Standard base64 with padding (RFC 4648), as VTK's inline `binary` format wants it.
pub fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ALPHABET[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// One `format="binary"` data array: base64 of the UInt32 byte count, then base64 of the
/// little-endian values (encoded separately, as VTK reads the header on its own).
fn binary_array(
    w: &mut impl Write,
    kind: &str,
    name: &str,
    components: usize,
    bytes: &[u8],
) -> std::io::Result<()> {
    let components = if components > 1 {
        format!(" NumberOfComponents=\"{components}\"")
    } else {
        String::new()
    };
    writeln!(
        w,
        "        <DataArray type=\"{kind}\" Name=\"{name}\"{components} format=\"binary\">"
    )?;
    writeln!(
        w,
        "          {}{}",
        base64(&(bytes.len() as u32).to_le_bytes()),
        base64(bytes)
    )?;
    writeln!(w, "        </DataArray>")
}

/// The same frame as [`write_vtp`] with the per-particle arrays in VTK's inline binary
/// format: about half the size at large N, and read without parsing text.
pub fn write_vtp_binary(
    w: &mut impl Write,
    header: &StepHeader,
    states: &[ParticleState],
    rotation: Option<&[RotationState]>,
) -> std::io::Result<()> {
    let n = states.len();
    let f64s = |values: &mut dyn Iterator<Item = f64>| -> Vec<u8> {
        values.flat_map(|v| v.to_le_bytes()).collect()
    };
    let i64s = |range: std::ops::Range<usize>| -> Vec<u8> {
        range.flat_map(|v| (v as i64).to_le_bytes()).collect()
    };
    // The ASCII writer's head (the field data) up to the point data.
    let mut head = Vec::new();
    write_vtp(&mut head, header, &[], None)?;
    let head = String::from_utf8(head).expect("ASCII");
    let field_end = head.find("    <Piece").expect("a piece");
    w.write_all(&head.as_bytes()[..field_end])?;
    writeln!(
        w,
        "    <Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">"
    )?;
    writeln!(
        w,
        "      <PointData Vectors=\"velocity\" Scalars=\"radius\">"
    )?;
    let velocity = f64s(&mut states.iter().flat_map(|p| [p.vx * MM, p.vy * MM, 0.0]));
    binary_array(w, "Float64", "velocity", 3, &velocity)?;
    let radius = f64s(&mut states.iter().map(|p| p.diameter * MM / 2.0));
    binary_array(w, "Float64", "radius", 1, &radius)?;
    binary_array(w, "Int64", "id", 1, &i64s(0..n))?;
    if let Some(r) = rotation {
        binary_array(
            w,
            "Float64",
            "omega",
            1,
            &f64s(&mut r.iter().map(|r| r.omega)),
        )?;
        binary_array(
            w,
            "Float64",
            "angle",
            1,
            &f64s(&mut r.iter().map(|r| r.angle)),
        )?;
    }
    writeln!(w, "      </PointData>")?;
    writeln!(w, "      <Points>")?;
    let position = f64s(&mut states.iter().flat_map(|p| [p.x * MM, p.y * MM, 0.0]));
    binary_array(w, "Float64", "position", 3, &position)?;
    writeln!(w, "      </Points>")?;
    writeln!(w, "      <Verts>")?;
    binary_array(w, "Int64", "connectivity", 1, &i64s(0..n))?;
    binary_array(w, "Int64", "offsets", 1, &i64s(1..n + 1))?;
    writeln!(w, "      </Verts>")?;
    writeln!(w, "    </Piece>")?;
    writeln!(w, "  </PolyData>")?;
    writeln!(w, "</VTKFile>")
}

/// Size and speed of the GIF.
#[derive(Debug, Clone, Copy)]
pub struct GifOptions {
    pub width: u32,
    pub fps: u32,
}

impl Default for GifOptions {
    fn default() -> Self {
        GifOptions {
            width: 400,
            fps: 20,
        }
    }
}

// Palette indices.
const BACKGROUND: u8 = 0;
const DISK: u8 = 1;
const EDGE: u8 = 2;
const PLATE: u8 = 3;
const RISING: u8 = 4;
const PALETTE: [u8; 15] = [
    255, 255, 255, // background
    86, 150, 210, // disk falling or at rest
    30, 45, 80, // disk edge
    120, 120, 120, // plate
    213, 94, 0, // disk rising
];

/// Pixels between the GIF's edge and its caption.
const CAPTION_MARGIN: usize = 3;
/// Rows the caption's two lines take from the top of the GIF.
#[cfg(test)]
const CAPTION_ROWS: usize = CAPTION_MARGIN + 2 * font::HEIGHT + 3;

/// A 5 × 7 pixel font for the GIF's caption: the characters its two lines use, each as seven
/// rows of five bits (most significant bit on the left).
mod font {
    pub const WIDTH: usize = 5;
    pub const HEIGHT: usize = 7;
    /// Horizontal advance per character, pixels.
    pub const ADVANCE: usize = WIDTH + 1;

    /// The rows of `c`, or `None` for a character the font lacks (drawn as a space).
    pub fn glyph(c: char) -> Option<[u8; HEIGHT]> {
        Some(match c {
            '0' => [0x0e, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0e],
            '1' => [0x04, 0x0c, 0x04, 0x04, 0x04, 0x04, 0x0e],
            '2' => [0x0e, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1f],
            '3' => [0x1e, 0x01, 0x01, 0x0e, 0x01, 0x01, 0x1e],
            '4' => [0x02, 0x06, 0x0a, 0x12, 0x1f, 0x02, 0x02],
            '5' => [0x1f, 0x10, 0x1e, 0x01, 0x01, 0x11, 0x0e],
            '6' => [0x06, 0x08, 0x10, 0x1e, 0x11, 0x11, 0x0e],
            '7' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
            '8' => [0x0e, 0x11, 0x11, 0x0e, 0x11, 0x11, 0x0e],
            '9' => [0x0e, 0x11, 0x11, 0x0f, 0x01, 0x02, 0x0c],
            '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0c, 0x0c],
            '=' => [0x00, 0x00, 0x1f, 0x00, 0x1f, 0x00, 0x00],
            '-' => [0x00, 0x00, 0x00, 0x1f, 0x00, 0x00, 0x00],
            'a' => [0x00, 0x00, 0x0e, 0x01, 0x0f, 0x11, 0x0f],
            'c' => [0x00, 0x00, 0x0e, 0x10, 0x10, 0x11, 0x0e],
            'e' => [0x00, 0x00, 0x0e, 0x11, 0x1f, 0x10, 0x0e],
            'f' => [0x06, 0x09, 0x08, 0x1c, 0x08, 0x08, 0x08],
            'g' => [0x00, 0x0f, 0x11, 0x11, 0x0f, 0x01, 0x0e],
            'i' => [0x04, 0x00, 0x0c, 0x04, 0x04, 0x04, 0x0e],
            'l' => [0x0c, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e],
            'n' => [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11],
            'o' => [0x00, 0x00, 0x0e, 0x11, 0x11, 0x11, 0x0e],
            'r' => [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10],
            's' => [0x00, 0x00, 0x0e, 0x10, 0x0e, 0x01, 0x1e],
            't' => [0x08, 0x08, 0x1c, 0x08, 0x08, 0x09, 0x06],
            'y' => [0x00, 0x00, 0x11, 0x11, 0x0f, 0x01, 0x0e],
            _ => return None,
        })
    }
}

/// An animated GIF: the disks (rising ones orange), the plate as a grey band below the bed,
/// and a caption: the simulated time and cycle, and what the two disk colours mean.
pub struct GifWriter {
    encoder: gif::Encoder<BufWriter<File>>,
    path: PathBuf,
    width: u16,
    height: u16,
    /// Pixels per m.
    scale: f64,
    /// Height (m) at the top row.
    top: f64,
    /// Height (m) at the bottom row.
    bottom: f64,
    box_width: f64,
    periodic: bool,
    delay: u16,
    pixels: Vec<u8>,
    frames: usize,
}

impl GifWriter {
    /// The height of the picture is fixed from the scene: the plate's lowest point up to the
    /// lid, or to the initial bed's height (rows of N / (L/d0) disks) plus room to fly.
    pub fn create(path: &Path, scene: &Scene, options: GifOptions) -> Result<GifWriter> {
        if options.width < 16 || options.width > 4096 {
            return Err(ExportError::Invalid(
                "--gif-width must be between 16 and 4096 pixels",
            ));
        }
        let d0 = scene.d0();
        let box_width = scene.width();
        let amplitude = scene.amplitude() * (1.0 + scene.plate.modulation.abs());
        let rows = (scene.particles.count as f64 / scene.container.width_d0.max(1.0)).ceil();
        let top = match scene.container.lid_height_d0 {
            Some(h) => h * d0,
            None => (rows * 1.6 + 6.0) * d0 + 2.0 * amplitude,
        };
        let bottom = -amplitude - 1.5 * d0;
        let scale = options.width as f64 / box_width;
        let height = (((top - bottom) * scale).ceil() as u32).clamp(8, 4096);
        let file = File::create(path).map_err(|e| ExportError::file("create", path, e))?;
        let mut encoder = gif::Encoder::new(
            BufWriter::new(file),
            options.width as u16,
            height as u16,
            &PALETTE,
        )
        .map_err(|e| ExportError::file("write", path, e))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| ExportError::file("write", path, e))?;
        Ok(GifWriter {
            encoder,
            path: path.to_path_buf(),
            width: options.width as u16,
            height: height as u16,
            scale,
            top,
            bottom,
            box_width,
            periodic: scene.container.sides == Sides::Periodic,
            delay: (100 / options.fps.clamp(1, 100)) as u16,
            pixels: vec![BACKGROUND; options.width as usize * height as usize],
            frames: 0,
        })
    }

    pub fn frames(&self) -> usize {
        self.frames
    }

    /// (width, height) in pixels.
    pub fn size(&self) -> (u16, u16) {
        (self.width, self.height)
    }

    /// Draws and appends one frame.
    pub fn frame(&mut self, header: &StepHeader, states: &[ParticleState]) -> Result<()> {
        let (w, h) = (self.width as usize, self.height as usize);
        self.pixels.fill(BACKGROUND);
        // The plate: everything below z0(x) = A(x) sin φ.
        for col in 0..w {
            let x = (col as f64 + 0.5) / self.scale;
            let z0 = header.plate_height(x, self.box_width);
            let row0 = self.row(z0).clamp(0, h as i64) as usize;
            for row in row0..h {
                self.pixels[row * w + col] = PLATE;
            }
        }
        for p in states {
            let r = p.diameter / 2.0 * self.scale;
            let fill = if p.vy > 0.0 { RISING } else { DISK };
            let cx = p.x * self.scale;
            self.disk(cx, p.y, r, fill);
            if self.periodic {
                let l = self.box_width * self.scale;
                if cx < r {
                    self.disk(cx + l, p.y, r, fill);
                }
                if cx > l - r {
                    self.disk(cx - l, p.y, r, fill);
                }
            }
        }
        self.caption(header);
        let frame = gif::Frame {
            width: self.width,
            height: self.height,
            delay: self.delay,
            buffer: Cow::Borrowed(&self.pixels),
            ..gif::Frame::default()
        };
        self.encoder
            .write_frame(&frame)
            .map_err(|e| ExportError::file("write", &self.path, e))?;
        self.frames += 1;
        Ok(())
    }

    /// Top left: "t = 0.350 s  cycle 17", then a swatch of each disk colour and its meaning.
    fn caption(&mut self, header: &StepHeader) {
        const MARGIN: usize = CAPTION_MARGIN;
        let line = font::HEIGHT + 3;
        let time = format!("t = {:.3} s  cycle {}", header.time, header.cycle);
        self.text(MARGIN, MARGIN, &time);
        let y = MARGIN + line;
        let mut x = MARGIN;
        for (colour, meaning) in [(RISING, "rising"), (DISK, "falling or at rest")] {
            self.swatch(x, y, colour);
            x += font::HEIGHT + 3;
            x = self.text(x, y, meaning) + 2 * font::ADVANCE;
        }
    }

    /// Draws `s` with its top left at pixel (x, y), clipped to the picture; returns the x
    /// after it.
    fn text(&mut self, x: usize, y: usize, s: &str) -> usize {
        let mut at = x;
        for c in s.chars() {
            if let Some(rows) = font::glyph(c) {
                for (dy, bits) in rows.iter().enumerate() {
                    for dx in 0..font::WIDTH {
                        if bits & (1 << (font::WIDTH - 1 - dx)) != 0 {
                            self.put(at + dx, y + dy, EDGE);
                        }
                    }
                }
            }
            at += font::ADVANCE;
        }
        at
    }

    /// A filled square of `colour` with an edge, one glyph high.
    fn swatch(&mut self, x: usize, y: usize, colour: u8) {
        for dy in 0..font::HEIGHT {
            for dx in 0..font::HEIGHT {
                let edge = dx == 0 || dy == 0 || dx == font::HEIGHT - 1 || dy == font::HEIGHT - 1;
                self.put(x + dx, y + dy, if edge { EDGE } else { colour });
            }
        }
    }

    fn put(&mut self, x: usize, y: usize, colour: u8) {
        let (w, h) = (self.width as usize, self.height as usize);
        if x < w && y < h {
            self.pixels[y * w + x] = colour;
        }
    }

    fn row(&self, height: f64) -> i64 {
        ((self.top - height) * self.scale).floor() as i64
    }

    /// A filled disk with a one-pixel edge; `cx` in pixels, `y` in m, `r` in pixels.
    fn disk(&mut self, cx: f64, y: f64, r: f64, fill: u8) {
        if y > self.top + r / self.scale || y < self.bottom - r / self.scale {
            return;
        }
        let (w, h) = (self.width as i64, self.height as i64);
        let cy = (self.top - y) * self.scale;
        let r = r.max(0.75);
        let inner = (r - 1.0).max(0.0);
        for row in ((cy - r).floor() as i64).max(0)..=((cy + r).ceil() as i64).min(h - 1) {
            for col in ((cx - r).floor() as i64).max(0)..=((cx + r).ceil() as i64).min(w - 1) {
                let dx = col as f64 + 0.5 - cx;
                let dy = row as f64 + 0.5 - cy;
                let d2 = dx * dx + dy * dy;
                if d2 <= r * r {
                    self.pixels[(row * w + col) as usize] = if d2 >= inner * inner && r > 2.0 {
                        EDGE
                    } else {
                        fill
                    };
                }
            }
        }
    }

    /// Ends the GIF; returns its path.
    pub fn finish(self) -> Result<PathBuf> {
        let path = self.path.clone();
        let mut inner = self
            .encoder
            .into_inner()
            .map_err(|e| ExportError::file("write", &path, e))?;
        inner
            .flush()
            .map_err(|e| ExportError::file("write", &path, e))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        Scene::parse(
            r#"
            [particles]
            count = 20
            [container]
            width_d0 = 10
            sides = "periodic"
            [plate]
            frequency_hz = 50
            amplitude_d0 = 0.5
            modulation = 0.3
            [contact]
            stiffness_per_s2 = 5e6
            normal_damping_per_s = 500
            [run]
            integrator = "verlet"
            steps_per_cycle = 16
            "#,
            "export-test",
            &[],
        )
        .unwrap()
    }

    fn sample(scene: &Scene, step: u64) -> (StepHeader, Vec<ParticleState>) {
        let d0 = scene.d0();
        let header = StepHeader {
            step,
            time: step as f64 * scene.time_step(),
            phase: std::f64::consts::TAU * step as f64 / 16.0,
            cycle: step / 16,
            frequency: 50.0,
            amplitude: scene.amplitude(),
            modulation: 0.3,
            particle_count: 20,
            time_step: scene.time_step(),
            ..Default::default()
        };
        let states = (0..20)
            .map(|i| ParticleState {
                x: ((i % 10) as f64 + 0.5) * d0,
                y: ((i / 10) as f64 + 0.6) * d0 + step as f64 * 1e-5,
                vx: 1e-3 * i as f64,
                vy: if i % 2 == 0 { 0.01 } else { -0.02 },
                x_unwrapped: ((i % 10) as f64 + 0.5) * d0,
                diameter: d0 * (1.0 + 0.01 * i as f64),
            })
            .collect();
        (header, states)
    }

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("export-test-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A minimal XML well-formedness check: every tag closes in order, attributes quoted.
    fn check_xml(text: &str) -> Vec<String> {
        assert!(text.starts_with("<?xml version=\"1.0\"?>"));
        let mut stack: Vec<String> = Vec::new();
        let mut opened = Vec::new();
        let mut rest = &text[text.find("?>").unwrap() + 2..];
        while let Some(start) = rest.find('<') {
            let end = rest[start..].find('>').expect("tag closes") + start;
            let tag = &rest[start + 1..end];
            assert_eq!(tag.matches('"').count() % 2, 0, "quoted attributes: {tag}");
            if let Some(name) = tag.strip_prefix('/') {
                assert_eq!(stack.pop().as_deref(), Some(name), "closing order");
            } else {
                let name = tag.split_whitespace().next().unwrap().trim_end_matches('/');
                opened.push(name.to_string());
                if !tag.ends_with('/') {
                    stack.push(name.to_string());
                }
            }
            rest = &rest[end + 1..];
        }
        assert!(stack.is_empty(), "unclosed: {stack:?}");
        assert!(rest.trim().is_empty());
        opened
    }

    fn array<'a>(text: &'a str, name: &str) -> Vec<&'a str> {
        let key = format!("Name=\"{name}\"");
        let at = text.find(&key).unwrap_or_else(|| panic!("array {name}"));
        let body = &text[at..];
        let body = &body[body.find('>').unwrap() + 1..body.find("</DataArray>").unwrap()];
        body.split_whitespace().collect()
    }

    #[test]
    fn vtp_is_well_formed_and_holds_every_particle_losslessly() {
        let scene = scene();
        let (header, states) = sample(&scene, 32);
        let mut bytes = Vec::new();
        write_vtp(&mut bytes, &header, &states, None).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        let tags = check_xml(&text);
        assert!(tags.contains(&"Piece".to_string()) && tags.contains(&"Verts".to_string()));
        assert!(text.contains("NumberOfPoints=\"20\""));
        let positions = array(&text, "position");
        assert_eq!(positions.len(), 60);
        let velocity = array(&text, "velocity");
        assert_eq!(velocity.len(), 60);
        let radius = array(&text, "radius");
        assert_eq!(radius.len(), 20);
        // Shortest round-trip text: the numbers read back bit for bit.
        for (i, p) in states.iter().enumerate() {
            assert_eq!(positions[3 * i].parse::<f64>().unwrap(), p.x * MM);
            assert_eq!(positions[3 * i + 1].parse::<f64>().unwrap(), p.y * MM);
            assert_eq!(velocity[3 * i + 1].parse::<f64>().unwrap(), p.vy * MM);
            assert_eq!(radius[i].parse::<f64>().unwrap(), p.diameter * MM / 2.0);
        }
        assert_eq!(array(&text, "offsets").last(), Some(&"20"));
        assert_eq!(array(&text, "connectivity").len(), 20);
        assert_eq!(array(&text, "TIME"), vec![header.time.to_string()]);
    }

    fn unbase64(text: &str) -> Vec<u8> {
        let value = |c: u8| match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        };
        let mut out = Vec::new();
        for chunk in text.as_bytes().chunks(4) {
            let pad = chunk.iter().filter(|c| **c == b'=').count();
            let n = chunk
                .iter()
                .map(|c| if *c == b'=' { 0 } else { value(*c) as u32 })
                .fold(0u32, |n, v| n << 6 | v);
            out.extend_from_slice(&n.to_be_bytes()[1..4 - pad]);
        }
        out
    }

    #[test]
    fn base64_matches_rfc_4648() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded);
            assert_eq!(unbase64(coded), plain.as_bytes());
        }
    }

    #[test]
    fn binary_vtp_is_well_formed_and_decodes_bit_for_bit() {
        let scene = scene();
        let (header, states) = sample(&scene, 32);
        let mut bytes = Vec::new();
        write_vtp_binary(&mut bytes, &header, &states, None).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        check_xml(&text);
        assert!(text.contains("NumberOfPoints=\"20\""));
        let decode = |name: &str| -> Vec<u8> {
            let coded = array(&text, name).concat();
            // The 4-byte header is its own base64 group of 8 characters.
            let header = unbase64(&coded[..8]);
            let data = unbase64(&coded[8..]);
            assert_eq!(
                u32::from_le_bytes(header.try_into().unwrap()) as usize,
                data.len()
            );
            data
        };
        let f64s = |b: Vec<u8>| -> Vec<f64> {
            b.chunks(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect()
        };
        let position = f64s(decode("position"));
        let velocity = f64s(decode("velocity"));
        let radius = f64s(decode("radius"));
        assert_eq!(position.len(), 60);
        for (i, p) in states.iter().enumerate() {
            assert_eq!(position[3 * i], p.x * MM);
            assert_eq!(position[3 * i + 1], p.y * MM);
            assert_eq!(velocity[3 * i + 1], p.vy * MM);
            assert_eq!(radius[i], p.diameter * MM / 2.0);
        }
        let offsets = decode("offsets");
        assert_eq!(
            i64::from_le_bytes(offsets[152..160].try_into().unwrap()),
            20
        );
        assert_eq!(array(&text, "TIME"), vec![header.time.to_string()]);
    }

    fn rotations(n: usize) -> Vec<RotationState> {
        (0..n)
            .map(|i| RotationState {
                omega: 0.37 * i as f64 - 3.0,
                angle: -1.0 / (1.0 + i as f64),
            })
            .collect()
    }

    /// ω and θ as `omegaz` and `theta` after `radius`, bit for bit; without rotation the
    /// columns are the paper's model's, unchanged.
    #[test]
    fn a_rotating_dump_adds_omegaz_and_theta_after_radius() {
        let scene = scene();
        let (_, states) = sample(&scene, 5);
        let rotation = rotations(states.len());
        let dir = dir("rotating-dump");
        let file = dir.join("dump.lammpstrj");
        let mut dump = LammpsDump::create(&file, &scene).unwrap();
        dump.frame_rotating(0, &states, Some(&rotation)).unwrap();
        dump.frame(1, &states).unwrap();
        dump.finish().unwrap();
        let text = std::fs::read_to_string(&file).unwrap();
        let headers: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix("ITEM: ATOMS "))
            .collect();
        assert_eq!(
            headers,
            vec![
                "id type x y z ix iy iz vx vy vz radius omegaz theta",
                "id type x y z ix iy iz vx vy vz radius"
            ]
        );
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip_while(|l| !l.starts_with("ITEM: ATOMS"))
            .skip(1)
            .take(states.len())
            .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
            .collect();
        for (row, r) in rows.iter().zip(&rotation) {
            assert_eq!(row.len(), 14);
            assert_eq!((row[12], row[13]), (r.omega, r.angle));
        }
        let mut short = LammpsDump::create(&file, &scene).unwrap();
        let refused = short.frame_rotating(0, &states, Some(&rotation[1..]));
        assert!(refused
            .unwrap_err()
            .to_string()
            .contains("one rotation per particle"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn rotating_vtp_frames_carry_omega_and_angle_in_both_formats() {
        let scene = scene();
        let (header, states) = sample(&scene, 9);
        let rotation = rotations(states.len());
        let mut bytes = Vec::new();
        write_vtp(&mut bytes, &header, &states, Some(&rotation)).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        check_xml(&text);
        let omega = array(&text, "omega");
        let angle = array(&text, "angle");
        assert_eq!((omega.len(), angle.len()), (20, 20));
        for (i, r) in rotation.iter().enumerate() {
            assert_eq!(omega[i].parse::<f64>().unwrap(), r.omega);
            assert_eq!(angle[i].parse::<f64>().unwrap(), r.angle);
        }
        let mut bytes = Vec::new();
        write_vtp_binary(&mut bytes, &header, &states, Some(&rotation)).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        check_xml(&text);
        for (name, want) in [
            (
                "omega",
                rotation.iter().map(|r| r.omega).collect::<Vec<_>>(),
            ),
            ("angle", rotation.iter().map(|r| r.angle).collect()),
        ] {
            let coded = array(&text, name).concat();
            let data = unbase64(&coded[8..]);
            let got: Vec<f64> = data
                .chunks(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect();
            assert_eq!(got, want, "{name}");
        }
        let mut plain = Vec::new();
        write_vtp(&mut plain, &header, &states, None).unwrap();
        assert!(!String::from_utf8(plain).unwrap().contains("Name=\"omega\""));
    }

    /// A particle that crossed the seam once to the right carries image flag 1, so x + ix·L
    /// is its unwrapped position; one that crossed twice to the left carries −2.
    #[test]
    fn the_dump_carries_image_flags_for_the_unwrapped_x() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/fig1b.toml");
        let scene = Scene::load(&path, &[]).unwrap();
        let l = scene.width();
        let state = |x: f64, xu: f64| ParticleState {
            x,
            y: 0.002,
            vx: 0.0,
            vy: 0.0,
            x_unwrapped: xu,
            diameter: 1e-3,
        };
        let dir = std::env::temp_dir().join(format!("dump-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("dump.lammpstrj");
        let mut dump = LammpsDump::create(&file, &scene).unwrap();
        let states = [
            state(0.001, 0.001 + l),
            state(0.003, 0.003 - 2.0 * l),
            state(0.004, 0.004),
        ];
        dump.frame(0, &states).unwrap();
        dump.finish().unwrap();
        let text = std::fs::read_to_string(&file).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        assert!(text.starts_with("ITEM: TIMESTEP\n0\n"), "{text}");
        let columns: Vec<&str> = text
            .lines()
            .find_map(|l| l.strip_prefix("ITEM: ATOMS "))
            .unwrap()
            .split(' ')
            .collect();
        let ix = columns.iter().position(|c| *c == "ix").unwrap();
        let rows: Vec<Vec<&str>> = text
            .lines()
            .skip_while(|l| !l.starts_with("ITEM: ATOMS"))
            .skip(1)
            .map(|l| l.split(' ').collect())
            .collect();
        let flags: Vec<&str> = rows.iter().map(|r| r[ix]).collect();
        assert_eq!(flags, vec!["1", "-2", "0"]);
    }

    #[test]
    fn the_caption_shows_the_time() {
        let scene = scene();
        let out = dir("caption");
        std::fs::create_dir_all(&out).unwrap();
        let mut gif = GifWriter::create(&out.join("c.gif"), &scene, GifOptions::default()).unwrap();
        let (mut h, s) = sample(&scene, 3);
        let mut captions = Vec::new();
        for time in [0.125, 0.375] {
            h.time = time;
            gif.frame(&h, &s).unwrap();
            // The first line only: the time and cycle.
            let rows = CAPTION_MARGIN + font::HEIGHT;
            captions.push(gif.pixels[..rows * gif.width as usize].to_vec());
        }
        assert!(captions[0].contains(&EDGE));
        assert_ne!(captions[0], captions[1], "another time, another caption");
        // Every character of the caption exists in the font.
        for c in "t = 0.123456789 s  cycle rising falling or at rest".chars() {
            assert!(c == ' ' || font::glyph(c).is_some(), "{c}");
        }
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn boundary_vtp_draws_plate_walls_and_lid_where_they_are() {
        let scene = scene();
        let (header, _) = sample(&scene, 7);
        let geometry = BoundaryGeometry {
            width: 0.02,
            walls: true,
            lid: Some(0.03),
            top: 0.03,
        };
        let mut bytes = Vec::new();
        write_boundary_vtp(&mut bytes, &header, &geometry).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        check_xml(&text);
        assert!(text.contains(&format!("NumberOfPoints=\"{}\"", PLATE_POINTS + 6)));
        assert!(text.contains("NumberOfLines=\"4\""));
        // The plate's first point is z0(0) in mm; the lid's line is at its height.
        let position: Vec<f64> = array(&text, "position")
            .iter()
            .map(|v| v.parse().unwrap())
            .collect();
        let points: Vec<&[f64]> = position.chunks(3).collect();
        assert!((points[0][1] - header.plate_height(0.0, 0.02) * 1e3).abs() < 1e-9);
        assert!(points.iter().any(|p| p[0] == 20.0 && p[1] == 30.0));
        assert_eq!(array(&text, "boundary"), vec!["0", "1", "2", "3"]);
        let periodic = BoundaryGeometry {
            walls: false,
            lid: None,
            ..geometry
        };
        let mut bytes = Vec::new();
        write_boundary_vtp(&mut bytes, &header, &periodic).unwrap();
        assert!(String::from_utf8(bytes)
            .unwrap()
            .contains("NumberOfLines=\"1\""));
    }

    #[test]
    fn pvd_lists_every_frame_in_order_with_its_time() {
        let scene = scene();
        let out = dir("pvd");
        let args = ExportArgs {
            vtk_every: Some(4),
            ..ExportArgs::default()
        };
        let mut exports = Exports::new(&args, &out, &scene).unwrap();
        for step in 0..=40 {
            let (h, s) = sample(&scene, step);
            exports.push(&h, &s, None).unwrap();
        }
        let files = exports.finish().unwrap();
        assert_eq!(files, vec![out.join("vtk/run.pvd")]);
        let text = std::fs::read_to_string(&files[0]).unwrap();
        let tags = check_xml(&text);
        assert_eq!(tags.iter().filter(|t| *t == "DataSet").count(), 22);
        assert_eq!(text.matches("part=\"1\" file=\"boundary-").count(), 11);
        let mut last = -1.0;
        for line in text
            .lines()
            .filter(|l| l.contains("<DataSet") && l.contains("part=\"0\""))
        {
            let file = line
                .split("file=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap();
            let vtp = std::fs::read_to_string(out.join("vtk").join(file)).unwrap();
            check_xml(&vtp);
            let t: f64 = line
                .split("timestep=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap()
                .parse()
                .unwrap();
            assert!(t > last);
            last = t;
        }
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn gif_decodes_with_one_frame_per_interval() {
        let scene = scene();
        let out = dir("gif");
        let args = ExportArgs {
            gif: true,
            gif_width: 120,
            ..ExportArgs::default()
        };
        let mut exports = Exports::new(&args, &out, &scene).unwrap();
        // 16 steps per cycle, 8 frames per cycle by default: every 2nd step.
        for step in 0..32 {
            let (h, s) = sample(&scene, step);
            exports.push(&h, &s, None).unwrap();
        }
        exports.finish().unwrap();
        let file = File::open(out.join("run.gif")).unwrap();
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::Indexed);
        let mut decoder = options.read_info(file).unwrap();
        assert_eq!(decoder.width(), 120);
        let height = decoder.height();
        assert!(height > 20, "{height}");
        let mut frames = 0;
        let mut first: Option<Vec<u8>> = None;
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            assert_eq!((frame.width, frame.height), (120, height));
            let buffer = frame.buffer.to_vec();
            let (caption, picture) = buffer.split_at(CAPTION_ROWS * 120);
            // Disks, both colours, and the plate are drawn below the caption.
            for colour in [DISK, RISING, PLATE, BACKGROUND] {
                assert!(
                    picture.contains(&colour),
                    "colour {colour} in frame {frames}"
                );
            }
            // The caption: text and both swatches.
            for colour in [EDGE, DISK, RISING] {
                assert!(caption.contains(&colour), "caption colour {colour}");
            }
            if let Some(f) = &first {
                assert_ne!(f, &buffer, "the plate moves between frames");
            } else {
                first = Some(buffer);
            }
            frames += 1;
        }
        assert_eq!(frames, 16);
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn bad_intervals_are_refused() {
        let scene = scene();
        let out = dir("bad");
        let args = ExportArgs {
            vtk_every: Some(0),
            ..ExportArgs::default()
        };
        assert!(Exports::new(&args, &out, &scene)
            .unwrap_err()
            .to_string()
            .contains("at least 1"));
        let _ = std::fs::remove_dir_all(&out);
    }
}
