//! The scene: everything a run needs, read from a TOML file.
//!
//! Quantities are SI or multiples of the mean diameter d0, and every key names its unit
//! (`_hz`, `_d0`, `_per_s`, `_per_s2`, `_mm`, `_ms`, `_m_s2`). Unknown keys and values out of
//! range are errors naming the file, the key, the value and the allowed range.
//!
//! The scene is also what the simulation publishes once (bincode) for nodes that attach
//! late, which is why it lives in `msgs`.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Bytes that are not a bincode [`Scene`] of this build's layout (a damaged sample, a
/// recording or checkpoint of another version).
#[derive(Debug, thiserror::Error)]
#[error("scene bytes do not decode: {0}")]
pub struct SceneDecodeError(#[source] bincode::error::DecodeError);
use std::path::Path;

/// Standard gravity of the paper, m/s².
pub const PAPER_GRAVITY: f64 = 10.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    #[serde(default)]
    pub scene: Meta,
    pub particles: Particles,
    pub container: Container,
    pub plate: Plate,
    pub contact: Contact,
    #[serde(default)]
    pub gravity: Gravity,
    /// Coulomb friction with a tangential spring, and rotation (beyond the paper,
    /// docs/model.md §9); absent: none.
    #[serde(default)]
    pub friction: Friction,
    #[serde(default)]
    pub initial: Initial,
    pub run: Run,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Particles {
    /// N, the number of disks.
    pub count: u64,
    /// d0, the mean diameter, in mm (the paper's d0 = 1 mm).
    #[serde(default = "one")]
    pub diameter_mm: f64,
    /// w: diameters are uniform in [d0(1 - w/2), d0(1 + w/2)].
    #[serde(default)]
    pub polydispersity: f64,
    /// Seed of every random choice of the run (diameters, positions, velocities).
    #[serde(default = "one_u64")]
    pub seed: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sides {
    /// x = 0 and x = L are the same line (minimum image).
    Periodic,
    /// Fixed vertical walls at x = 0 and x = L.
    Walls,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Container {
    /// L / d0, the width of the box.
    pub width_d0: f64,
    pub sides: Sides,
    /// Height of a fixed lid above the plate's rest line, in d0. Beyond the paper (whose top
    /// is open); used to confine the elastic-gas test.
    #[serde(default)]
    pub lid_height_d0: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plate {
    /// f, Hz.
    pub frequency_hz: f64,
    /// A0 / d0.
    pub amplitude_d0: f64,
    /// B, the spatial modulation A(x) = A0 [1 - B cos(2πx/L)].
    #[serde(default)]
    pub modulation: f64,
    /// Initial phase φ(0), rad.
    #[serde(default)]
    pub initial_phase_rad: f64,
}

/// The three contact laws (docs/model.md §1), either as rates or as restitution and contact time.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    /// Y, the mass-normalised stiffness, s⁻².
    pub stiffness_per_s2: Option<f64>,
    /// γ, the normal dissipation rate, s⁻¹.
    pub normal_damping_per_s: Option<f64>,
    /// Pair restitution e and contact time t_c (docs/model.md §3), an alternative to Y and γ.
    pub pair_restitution: Option<f64>,
    pub pair_contact_time_ms: Option<f64>,
    /// Plate/wall restitution and contact time, another alternative to Y and γ.
    pub wall_restitution: Option<f64>,
    pub wall_contact_time_ms: Option<f64>,
    /// γ_s, the shear friction rate, s⁻¹.
    pub shear_damping_per_s: Option<f64>,
    /// γ_s · f (dimensionless): the paper's "γ_s = 200g/f" is 2000 in reading C. γ_s follows
    /// the drive frequency, also when it changes at run time.
    pub shear_damping_times_frequency: Option<f64>,
    /// Shear friction between particles and the side walls (the paper switches it off alone).
    #[serde(default = "yes")]
    pub wall_shear: bool,
    /// Shear friction between particles and the plate.
    #[serde(default = "yes")]
    pub plate_shear: bool,
    /// Clip the dashpot so that the normal force never pulls (not the paper's law).
    #[serde(default)]
    pub clip_attraction: bool,
    /// The elastic normal law: the paper's linear spring, or Hertz's δ^{3/2} (beyond the
    /// paper, docs/model.md §9).
    #[serde(default)]
    pub normal_law: NormalLaw,
    /// Y_H of the Hertz law a = Y_H |δ|^{3/2}, in m^{-1/2} s⁻² (with `normal_law = "hertz"`,
    /// in place of Y).
    pub hertz_stiffness_per_s2_per_sqrt_m: Option<f64>,
    /// The largest overlap at which the stability check takes Hertz's stiffness
    /// dF/dδ = 1.5 Y_H √δ, in d0.
    #[serde(default = "hertz_max_overlap")]
    pub hertz_max_overlap_d0: f64,
}

/// The elastic normal law (docs/model.md §1, §9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NormalLaw {
    /// a = Y δ, the paper's eq. 1a.
    #[default]
    Linear,
    /// a = Y_H |δ|^{3/2}, beyond the paper.
    Hertz,
}

/// Coulomb friction with a tangential spring (Cundall-Strack), separately for pairs, the
/// side walls and the plate (docs/model.md §9). Each contact type's law is on when its μ
/// is above 0; it then needs a tangential stiffness or damping. Any law on turns rotation on.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Friction {
    /// μ between particles (0: no Coulomb law).
    #[serde(default)]
    pub pair_mu: f64,
    /// k_t / Y between particles (the linear law only), dimensionless.
    pub pair_stiffness_ratio: Option<f64>,
    /// k_t between particles, s⁻² (an alternative to the ratio).
    pub pair_stiffness_per_s2: Option<f64>,
    /// γ_t, the tangential damping inside the Coulomb limit between particles, s⁻¹.
    #[serde(default)]
    pub pair_damping_per_s: f64,
    /// μ with the side walls.
    #[serde(default)]
    pub wall_mu: f64,
    pub wall_stiffness_ratio: Option<f64>,
    pub wall_stiffness_per_s2: Option<f64>,
    #[serde(default)]
    pub wall_damping_per_s: f64,
    /// μ with the plate.
    #[serde(default)]
    pub plate_mu: f64,
    pub plate_stiffness_ratio: Option<f64>,
    pub plate_stiffness_per_s2: Option<f64>,
    #[serde(default)]
    pub plate_damping_per_s: f64,
}

/// One contact type's tangential law, resolved to rates (docs/model.md §9).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TangentialRates {
    /// μ (0: off).
    pub mu: f64,
    /// k_t, s⁻².
    pub stiffness: f64,
    /// γ_t, s⁻¹.
    pub damping: f64,
}

impl TangentialRates {
    /// Whether this law acts at all.
    pub fn on(&self) -> bool {
        self.mu > 0.0 && (self.stiffness > 0.0 || self.damping > 0.0)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gravity {
    /// g, m/s² downwards; 0 switches gravity off.
    #[serde(default = "paper_g")]
    pub g_m_s2: f64,
    /// A component of gravity along +x, m/s², so that the plate is an incline (beyond the
    /// paper; only with friction or the Hertz law, docs/model.md §9).
    #[serde(default)]
    pub x_m_s2: f64,
}

impl Default for Gravity {
    fn default() -> Self {
        Gravity {
            g_m_s2: PAPER_GRAVITY,
            x_m_s2: 0.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// Rows on the bottom, touching.
    Regular,
    /// Random, non-overlapping, in a region `height_factor` times the dense-packing height.
    Random,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Velocities {
    Zero,
    Random,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    #[serde(default = "regular")]
    pub placement: Placement,
    #[serde(default = "zero_velocities")]
    pub velocities: Velocities,
    /// Standard deviation of each random velocity component, m/s.
    #[serde(default = "tenth")]
    pub speed_m_s: f64,
    /// The random region is this many times the dense-packing height (the paper: 7).
    #[serde(default = "seven")]
    pub height_factor: f64,
    /// Start from the particles of a LAMMPS data file or of the last frame of a LAMMPS
    /// dump (positions, velocities, radii; `run --dump-every` writes such dumps) instead of
    /// `placement` and `velocities`; a relative path is taken from the scene file's folder.
    #[serde(default)]
    pub from_file: Option<String>,
    /// The file's length unit in m (1e-3: the mm of `run --dump-every`); its velocities are
    /// in that unit per second.
    #[serde(default = "milli")]
    pub from_file_length_m: f64,
}

fn milli() -> f64 {
    1e-3
}

impl Default for Initial {
    fn default() -> Self {
        Initial {
            placement: Placement::Regular,
            velocities: Velocities::Zero,
            speed_m_s: 0.1,
            height_factor: 7.0,
            from_file: None,
            from_file_length_m: 1e-3,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IntegratorKind {
    /// Gear 5th-order predictor-corrector, the paper's.
    Gear5,
    /// Velocity Verlet.
    Verlet,
}

impl fmt::Display for IntegratorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            IntegratorKind::Gear5 => "gear5",
            IntegratorKind::Verlet => "verlet",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Run {
    pub integrator: IntegratorKind,
    /// Steps per drive cycle at the scene's frequency; fixes dt = 1 / (f · steps_per_cycle)
    /// for the whole run (a later change of f keeps dt).
    pub steps_per_cycle: u64,
    /// Cycles before measuring (the paper: 10 or 20).
    #[serde(default = "ten")]
    pub relax_cycles: u64,
    /// Cycles averaged (the paper: up to 200).
    #[serde(default = "ten")]
    pub measure_cycles: u64,
    /// Run past the integrator's stability check (only for tests of that check).
    #[serde(default)]
    pub skip_stability_check: bool,
}

fn one() -> f64 {
    1.0
}
fn one_u64() -> u64 {
    1
}
fn yes() -> bool {
    true
}
fn hertz_max_overlap() -> f64 {
    0.05
}
fn paper_g() -> f64 {
    PAPER_GRAVITY
}
fn regular() -> Placement {
    Placement::Regular
}
fn zero_velocities() -> Velocities {
    Velocities::Zero
}
fn tenth() -> f64 {
    0.1
}
fn seven() -> f64 {
    7.0
}
fn ten() -> u64 {
    10
}

/// Y and γ resolved from whichever form the scene used, plus γ_s at a given frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactRates {
    /// Y, s⁻².
    pub stiffness: f64,
    /// γ, s⁻¹.
    pub normal_damping: f64,
}

/// Restitution and contact time of the linear spring-dashpot (docs/model.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CollisionForm {
    pub restitution: f64,
    pub contact_time_s: f64,
}

impl ContactRates {
    /// Pair: ω0² = 2Y, damping 2γ, t_c = π / sqrt(2Y - γ²), e = exp(-γ t_c); overdamped: e = 0.
    pub fn pair(&self) -> CollisionForm {
        let disc = 2.0 * self.stiffness - self.normal_damping.powi(2);
        if disc <= 0.0 {
            return CollisionForm {
                restitution: 0.0,
                contact_time_s: f64::INFINITY,
            };
        }
        let tc = std::f64::consts::PI / disc.sqrt();
        CollisionForm {
            restitution: (-self.normal_damping * tc).exp(),
            contact_time_s: tc,
        }
    }

    /// Plate or wall: ω0² = Y, damping γ, t_c = π / sqrt(Y - γ²/4), e = exp(-γ t_c / 2).
    pub fn wall(&self) -> CollisionForm {
        let disc = self.stiffness - self.normal_damping.powi(2) / 4.0;
        if disc <= 0.0 {
            return CollisionForm {
                restitution: 0.0,
                contact_time_s: f64::INFINITY,
            };
        }
        let tc = std::f64::consts::PI / disc.sqrt();
        CollisionForm {
            restitution: (-self.normal_damping * tc / 2.0).exp(),
            contact_time_s: tc,
        }
    }

    /// Inverse of [`ContactRates::pair`]: γ = -ln e / t_c, Y = ((π/t_c)² + γ²) / 2.
    pub fn from_pair(e: f64, tc: f64) -> Self {
        let g = -e.ln() / tc;
        ContactRates {
            stiffness: ((std::f64::consts::PI / tc).powi(2) + g * g) / 2.0,
            normal_damping: g,
        }
    }

    /// Inverse of [`ContactRates::wall`]: γ = -2 ln e / t_c, Y = (π/t_c)² + γ²/4.
    pub fn from_wall(e: f64, tc: f64) -> Self {
        let g = -2.0 * e.ln() / tc;
        ContactRates {
            stiffness: (std::f64::consts::PI / tc).powi(2) + g * g / 4.0,
            normal_damping: g,
        }
    }
}

/// A scene that could not be read or is out of range.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneError {
    /// The file (or `<string>`), so that a sweep's many scenes can be told apart.
    pub file: String,
    /// Dotted key, e.g. `plate.modulation`.
    pub key: String,
    pub value: String,
    /// What would be accepted, and how to get there.
    pub allowed: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.file, self.allowed)
        } else if self.value.is_empty() {
            write!(
                f,
                "{}: key `{}` is not allowed: {}",
                self.file, self.key, self.allowed
            )
        } else {
            write!(
                f,
                "{}: key `{}` = {} is not allowed: {}",
                self.file, self.key, self.value, self.allowed
            )
        }
    }
}

impl std::error::Error for SceneError {}

impl Scene {
    /// Reads, overrides (`section.key=value`) and validates a scene file.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SceneError {
            file: file.clone(),
            key: String::new(),
            value: String::new(),
            allowed: format!("cannot read the scene file ({e}); give the path of a .toml scene, e.g. scenes/fig1b.toml"),
        })?;
        let mut scene = Scene::parse(&text, &file, overrides)?;
        // The initial file is found from the scene file's folder, as the scene names it.
        if let (Some(f), Some(dir)) = (&scene.initial.from_file, path.parent()) {
            if Path::new(f).is_relative() && !dir.as_os_str().is_empty() {
                scene.initial.from_file = Some(dir.join(f).display().to_string());
            }
        }
        Ok(scene)
    }

    /// Parses TOML text; `file` names the source in errors.
    pub fn parse(text: &str, file: &str, overrides: &[String]) -> Result<Scene, SceneError> {
        let err = |key: &str, value: String, allowed: String| SceneError {
            file: file.to_string(),
            key: key.to_string(),
            value,
            allowed,
        };
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| SceneError {
            file: match e.span() {
                Some(span) => {
                    let (line, column) = line_and_column(text, span.start);
                    format!("{file}:{line}:{column}")
                }
                None => file.to_string(),
            },
            key: String::new(),
            value: String::new(),
            allowed: syntax_message(text, &e),
        })?;
        for o in overrides {
            apply_override(&mut table, o).map_err(|m| SceneError {
                file: format!("{file} (--set {o})"),
                key: o.split('=').next().unwrap_or("").trim().to_string(),
                value: o
                    .split_once('=')
                    .map(|x| x.1.to_string())
                    .unwrap_or_default(),
                allowed: m,
            })?;
        }
        // The path of the offending key comes from serde_path_to_error, so that a wrong type
        // or an unknown key is named as precisely as a value out of range.
        let value_at = |path: &str| -> String {
            let mut v = Some(&table);
            let mut leaf = None;
            for (k, part) in path.split('.').enumerate() {
                match v.and_then(|t| t.get(part)) {
                    Some(toml::Value::Table(t)) => v = Some(t),
                    Some(other) if k + 1 == path.split('.').count() => {
                        leaf = Some(other.to_string())
                    }
                    _ => v = None,
                }
            }
            leaf.unwrap_or_default()
        };
        let scene: Scene = serde_path_to_error::deserialize(toml::Value::Table(table.clone())).map_err(
            |e: serde_path_to_error::Error<toml::de::Error>| {
                let path = e.path().to_string();
                let key = if path == "." { String::new() } else { path };
                let message = e.inner().message().trim().to_string();
                let allowed = if key.is_empty() {
                    format!("{message} (every key is listed in scenes/README.md)")
                } else {
                    format!("{message}; every key, its unit and its range are listed in scenes/README.md")
                };
                err(&key, value_at(&key), allowed)
            },
        )?;
        scene
            .validate()
            .map_err(|(key, value, allowed)| err(&key, value, allowed))?;
        Ok(scene)
    }

    /// d0 in m.
    pub fn d0(&self) -> f64 {
        self.particles.diameter_mm * 1e-3
    }

    /// L in m.
    pub fn width(&self) -> f64 {
        self.container.width_d0 * self.d0()
    }

    /// A0 in m.
    pub fn amplitude(&self) -> f64 {
        self.plate.amplitude_d0 * self.d0()
    }

    /// Y and γ from whichever form the scene gives (validated to be exactly one).
    pub fn contact_rates(&self) -> ContactRates {
        let c = &self.contact;
        if c.normal_law == NormalLaw::Hertz {
            // The linear Y is not used: the Hertz law has Y_H instead.
            return ContactRates {
                stiffness: 0.0,
                normal_damping: c.normal_damping_per_s.unwrap_or(0.0),
            };
        }
        if let (Some(y), Some(g)) = (c.stiffness_per_s2, c.normal_damping_per_s) {
            ContactRates {
                stiffness: y,
                normal_damping: g,
            }
        } else if let (Some(e), Some(t)) = (c.pair_restitution, c.pair_contact_time_ms) {
            ContactRates::from_pair(e, t * 1e-3)
        } else if let (Some(e), Some(t)) = (c.wall_restitution, c.wall_contact_time_ms) {
            ContactRates::from_wall(e, t * 1e-3)
        } else {
            unreachable!("validate() requires one complete contact form")
        }
    }

    /// γ_s at drive frequency `f` (Hz).
    pub fn shear_damping_at(&self, f: f64) -> f64 {
        match (
            self.contact.shear_damping_per_s,
            self.contact.shear_damping_times_frequency,
        ) {
            (Some(g), _) => g,
            (None, Some(gf)) => gf / f,
            (None, None) => 0.0,
        }
    }

    /// dt = 1 / (f · steps_per_cycle), s.
    pub fn time_step(&self) -> f64 {
        1.0 / (self.plate.frequency_hz * self.run.steps_per_cycle as f64)
    }

    /// Drive strength Γ = A0 (2πf)² / g (∞ without gravity).
    pub fn drive_strength(&self) -> f64 {
        self.amplitude() * (std::f64::consts::TAU * self.plate.frequency_hz).powi(2)
            / self.gravity.g_m_s2
    }

    /// A stable identity of the scene: FNV-1a of its bincode encoding.
    pub fn id(&self) -> u64 {
        let bytes = self.to_bytes();
        bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ *b as u64).wrapping_mul(0x100_0000_01b3)
        })
    }

    /// bincode encoding, as published on the scene service.
    pub fn to_bytes(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard()).expect("scene encodes")
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Scene, SceneDecodeError> {
        bincode::serde::decode_from_slice(bytes, bincode::config::standard())
            .map(|(s, _)| s)
            .map_err(SceneDecodeError)
    }

    /// TOML text of the scene as run (after overrides), for summaries.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("scene serialises")
    }

    /// Range checks; returns (key, value, allowed range and fix).
    fn validate(&self) -> Result<(), (String, String, String)> {
        let p = &self.particles;
        if p.count == 0 || p.count > 10_000_000 {
            bad("particles.count", p.count, "allowed range is [1, 10000000]")?;
        }
        range(
            "particles.diameter_mm",
            p.diameter_mm,
            0.0,
            1000.0,
            true,
            false,
            " mm",
        )?;
        range(
            "particles.polydispersity",
            p.polydispersity,
            0.0,
            2.0,
            false,
            true,
            " (w; diameters span d0(1 ± w/2))",
        )?;
        let c = &self.container;
        range(
            "container.width_d0",
            c.width_d0,
            0.0,
            1e7,
            true,
            false,
            " d0",
        )?;
        let d_max = 1.0 + p.polydispersity / 2.0;
        let min_width = match c.sides {
            Sides::Periodic => 2.0 * d_max,
            Sides::Walls => d_max,
        };
        if c.width_d0 < min_width {
            bad(
                "container.width_d0",
                c.width_d0,
                &format!("the box must hold the largest disk: at least {min_width} d0 for {:?} sides with w = {}", c.sides, p.polydispersity),
            )?;
        }
        if let Some(h) = c.lid_height_d0 {
            range("container.lid_height_d0", h, 0.0, 1e7, true, false, " d0")?;
            // Dense random packing in 2D fills about 0.82 of the area.
            let area_needed = p.count as f64
                * std::f64::consts::FRAC_PI_4
                * (1.0 + p.polydispersity.powi(2) / 12.0);
            if area_needed > 0.82 * c.width_d0 * h {
                bad(
                    "particles.count",
                    p.count,
                    &format!(
                        "{} disks need about {:.0} d0² but the lidded box holds {:.0} d0²; raise container.lid_height_d0 or lower the count",
                        p.count,
                        area_needed / 0.82,
                        c.width_d0 * h
                    ),
                )?;
            }
        }
        let pl = &self.plate;
        range(
            "plate.frequency_hz",
            pl.frequency_hz,
            0.0,
            1e5,
            true,
            false,
            " Hz",
        )?;
        range(
            "plate.amplitude_d0",
            pl.amplitude_d0,
            0.0,
            1e3,
            false,
            false,
            " d0",
        )?;
        range(
            "plate.modulation",
            pl.modulation,
            0.0,
            1.0,
            false,
            false,
            " (B)",
        )?;
        range(
            "plate.initial_phase_rad",
            pl.initial_phase_rad,
            -1e6,
            1e6,
            false,
            false,
            " rad",
        )?;
        let ct = &self.contact;
        let forms = [
            (
                ct.stiffness_per_s2.is_some(),
                ct.normal_damping_per_s.is_some(),
                "stiffness_per_s2 + normal_damping_per_s",
            ),
            (
                ct.pair_restitution.is_some(),
                ct.pair_contact_time_ms.is_some(),
                "pair_restitution + pair_contact_time_ms",
            ),
            (
                ct.wall_restitution.is_some(),
                ct.wall_contact_time_ms.is_some(),
                "wall_restitution + wall_contact_time_ms",
            ),
        ];
        if ct.normal_law == NormalLaw::Hertz {
            return self.validate_hertz().and_then(|()| self.validate_rest());
        }
        if let Some(y) = ct.hertz_stiffness_per_s2_per_sqrt_m {
            bad(
                "contact.hertz_stiffness_per_s2_per_sqrt_m",
                y,
                "Y_H is the stiffness of the Hertz law: set contact.normal_law = \"hertz\" too, or remove the key",
            )?;
        }
        let complete = forms.iter().filter(|f| f.0 && f.1).count();
        if let Some(half) = forms.iter().find(|f| f.0 != f.1) {
            bad(
                "contact",
                half.2,
                &format!("give both keys of the form `{}`", half.2),
            )?;
        }
        if complete != 1 {
            bad(
                "contact",
                format!("{complete} forms"),
                "give exactly one of: stiffness_per_s2 + normal_damping_per_s, pair_restitution + pair_contact_time_ms, wall_restitution + wall_contact_time_ms",
            )?;
        }
        self.validate_rest()
    }

    /// The checks of [`Scene::validate`] after the normal law's form.
    fn validate_rest(&self) -> Result<(), (String, String, String)> {
        let ct = &self.contact;
        if let Some(y) = ct.stiffness_per_s2 {
            range(
                "contact.stiffness_per_s2",
                y,
                0.0,
                1e15,
                true,
                false,
                " s⁻²",
            )?;
        }
        if let Some(g) = ct.normal_damping_per_s {
            range(
                "contact.normal_damping_per_s",
                g,
                0.0,
                1e12,
                false,
                false,
                " s⁻¹",
            )?;
        }
        for (key, e, t) in [
            ("pair", ct.pair_restitution, ct.pair_contact_time_ms),
            ("wall", ct.wall_restitution, ct.wall_contact_time_ms),
        ] {
            if let (Some(e), Some(t)) = (e, t) {
                range(
                    &format!("contact.{key}_restitution"),
                    e,
                    0.0,
                    1.0,
                    true,
                    false,
                    " (e; 1 is elastic)",
                )?;
                range(
                    &format!("contact.{key}_contact_time_ms"),
                    t,
                    0.0,
                    1e6,
                    true,
                    false,
                    " ms",
                )?;
            }
        }
        match (ct.shear_damping_per_s, ct.shear_damping_times_frequency) {
            (Some(_), Some(_)) => bad(
                "contact.shear_damping_times_frequency",
                "set",
                "give either shear_damping_per_s or shear_damping_times_frequency, not both",
            )?,
            (Some(g), None) => range(
                "contact.shear_damping_per_s",
                g,
                0.0,
                1e12,
                false,
                false,
                " s⁻¹",
            )?,
            (None, Some(g)) => range(
                "contact.shear_damping_times_frequency",
                g,
                0.0,
                1e15,
                false,
                false,
                " (γ_s·f)",
            )?,
            (None, None) => {}
        }
        range(
            "gravity.g_m_s2",
            self.gravity.g_m_s2,
            0.0,
            1e6,
            false,
            false,
            " m/s² (0 switches gravity off)",
        )?;
        let i = &self.initial;
        range(
            "initial.speed_m_s",
            i.speed_m_s,
            0.0,
            1e3,
            false,
            false,
            " m/s",
        )?;
        range(
            "initial.height_factor",
            i.height_factor,
            1.0,
            1e4,
            false,
            false,
            "",
        )?;
        range(
            "initial.from_file_length_m",
            i.from_file_length_m,
            1e-12,
            1e6,
            false,
            false,
            " m",
        )?;
        self.validate_friction()?;
        let r = &self.run;
        if !STEPS_PER_CYCLE.contains(&r.steps_per_cycle) {
            bad(
                "run.steps_per_cycle",
                r.steps_per_cycle,
                &format!(
                    "allowed range is [{}, {}]",
                    STEPS_PER_CYCLE.start(),
                    STEPS_PER_CYCLE.end()
                ),
            )?;
        }
        if r.relax_cycles > 1_000_000 {
            bad(
                "run.relax_cycles",
                r.relax_cycles,
                "allowed range is [0, 1000000]",
            )?;
        }
        if r.measure_cycles > 1_000_000 {
            bad(
                "run.measure_cycles",
                r.measure_cycles,
                "allowed range is [0, 1000000]",
            )?;
        }
        Ok(())
    }
}

/// A refused key: (key, value, allowed range and fix).
fn bad(key: &str, v: impl fmt::Display, allowed: &str) -> Result<(), (String, String, String)> {
    Err((key.to_string(), v.to_string(), allowed.to_string()))
}
/// `v` within the range, or a refusal naming it.
fn range(
    key: &str,
    v: f64,
    lo: f64,
    hi: f64,
    lo_open: bool,
    hi_open: bool,
    unit: &str,
) -> Result<(), (String, String, String)> {
    let ok_lo = if lo_open { v > lo } else { v >= lo };
    let ok_hi = if hi_open { v < hi } else { v <= hi };
    if v.is_finite() && ok_lo && ok_hi {
        Ok(())
    } else {
        let l = if lo_open { "(" } else { "[" };
        let h = if hi_open { ")" } else { "]" };
        bad(key, v, &format!("allowed range is {l}{lo}, {hi}{h}{unit}"))
    }
}

impl Scene {
    /// The Hertz form of the normal law: Y_H and γ, and no linear or restitution form
    /// (a Hertz contact's restitution depends on the impact speed).
    fn validate_hertz(&self) -> Result<(), (String, String, String)> {
        let ct = &self.contact;
        let Some(y) = ct.hertz_stiffness_per_s2_per_sqrt_m else {
            return bad(
                "contact.hertz_stiffness_per_s2_per_sqrt_m",
                "missing",
                "contact.normal_law = \"hertz\" needs Y_H (m^-1/2 s^-2) in a = Y_H |δ|^{3/2}",
            );
        };
        range(
            "contact.hertz_stiffness_per_s2_per_sqrt_m",
            y,
            0.0,
            1e20,
            true,
            false,
            " m^-1/2 s⁻²",
        )?;
        if ct.normal_damping_per_s.is_none() {
            bad(
                "contact.normal_damping_per_s",
                "missing",
                "contact.normal_law = \"hertz\" needs γ, the dashpot's rate (0 for none)",
            )?;
        }
        for (key, given) in [
            ("contact.stiffness_per_s2", ct.stiffness_per_s2.is_some()),
            ("contact.pair_restitution", ct.pair_restitution.is_some()),
            (
                "contact.pair_contact_time_ms",
                ct.pair_contact_time_ms.is_some(),
            ),
            ("contact.wall_restitution", ct.wall_restitution.is_some()),
            (
                "contact.wall_contact_time_ms",
                ct.wall_contact_time_ms.is_some(),
            ),
        ] {
            if given {
                bad(
                    key,
                    "set",
                    "the Hertz law takes Y_H (contact.hertz_stiffness_per_s2_per_sqrt_m) and γ (contact.normal_damping_per_s) only; its restitution depends on the impact speed",
                )?;
            }
        }
        range(
            "contact.hertz_max_overlap_d0",
            ct.hertz_max_overlap_d0,
            0.0,
            1.0,
            true,
            false,
            " d0",
        )
    }

    /// The `[friction]` keys, the tilted gravity that needs them, and the integrator.
    fn validate_friction(&self) -> Result<(), (String, String, String)> {
        let f = &self.friction;
        let hertz = self.contact.normal_law == NormalLaw::Hertz;
        for (kind, mu, ratio, stiffness, damping) in [
            (
                "pair",
                f.pair_mu,
                f.pair_stiffness_ratio,
                f.pair_stiffness_per_s2,
                f.pair_damping_per_s,
            ),
            (
                "wall",
                f.wall_mu,
                f.wall_stiffness_ratio,
                f.wall_stiffness_per_s2,
                f.wall_damping_per_s,
            ),
            (
                "plate",
                f.plate_mu,
                f.plate_stiffness_ratio,
                f.plate_stiffness_per_s2,
                f.plate_damping_per_s,
            ),
        ] {
            range(
                &format!("friction.{kind}_mu"),
                mu,
                0.0,
                1e3,
                false,
                false,
                " (μ)",
            )?;
            if let Some(k) = ratio {
                range(
                    &format!("friction.{kind}_stiffness_ratio"),
                    k,
                    0.0,
                    1e3,
                    false,
                    false,
                    " (k_t/Y)",
                )?;
                if hertz {
                    bad(
                        &format!("friction.{kind}_stiffness_ratio"),
                        k,
                        &format!("k_t/Y needs the linear law's Y; with contact.normal_law = \"hertz\" give friction.{kind}_stiffness_per_s2"),
                    )?;
                }
                if stiffness.is_some() {
                    bad(
                        &format!("friction.{kind}_stiffness_per_s2"),
                        "set",
                        &format!("give either friction.{kind}_stiffness_ratio or friction.{kind}_stiffness_per_s2, not both"),
                    )?;
                }
            }
            if let Some(k) = stiffness {
                range(
                    &format!("friction.{kind}_stiffness_per_s2"),
                    k,
                    0.0,
                    1e15,
                    false,
                    false,
                    " s⁻²",
                )?;
            }
            range(
                &format!("friction.{kind}_damping_per_s"),
                damping,
                0.0,
                1e12,
                false,
                false,
                " s⁻¹",
            )?;
            if mu > 0.0
                && ratio.unwrap_or(0.0) == 0.0
                && stiffness.unwrap_or(0.0) == 0.0
                && damping == 0.0
            {
                bad(
                    &format!("friction.{kind}_mu"),
                    mu,
                    &format!("a Coulomb law needs a tangential stiffness or damping: set friction.{kind}_stiffness_ratio, friction.{kind}_stiffness_per_s2 or friction.{kind}_damping_per_s above 0, or μ = 0"),
                )?;
            }
        }
        if f.wall_mu > 0.0 && self.container.sides == Sides::Periodic {
            bad(
                "friction.wall_mu",
                f.wall_mu,
                "periodic sides have no walls: set container.sides = \"walls\" or friction.wall_mu = 0",
            )?;
        }
        range(
            "gravity.x_m_s2",
            self.gravity.x_m_s2,
            -1e6,
            1e6,
            false,
            false,
            " m/s²",
        )?;
        let frictional = self.frictional();
        if self.gravity.x_m_s2 != 0.0 && !frictional {
            bad(
                "gravity.x_m_s2",
                self.gravity.x_m_s2,
                "a tilted gravity runs on the frictional path only: set a [friction] μ above 0 or contact.normal_law = \"hertz\", or gravity.x_m_s2 = 0",
            )?;
        }
        Ok(())
    }

    /// Whether the scene calls for an effect beyond the paper's laws that runs on the
    /// frictional step (docs/model.md §9): a Coulomb law with μ above 0, or the Hertz law.
    pub fn frictional(&self) -> bool {
        self.contact.normal_law == NormalLaw::Hertz
            || self.tangential_rates().iter().any(TangentialRates::on)
    }

    /// The tangential laws of pairs, side walls and plate, in that order (k_t from k_t/Y
    /// where the ratio is given; off where μ = 0).
    pub fn tangential_rates(&self) -> [TangentialRates; 3] {
        let f = &self.friction;
        let y = self.contact_rates().stiffness;
        let law = |mu: f64, ratio: Option<f64>, k: Option<f64>, damping: f64| TangentialRates {
            mu,
            stiffness: ratio.map(|r| r * y).or(k).unwrap_or(0.0),
            damping,
        };
        [
            law(
                f.pair_mu,
                f.pair_stiffness_ratio,
                f.pair_stiffness_per_s2,
                f.pair_damping_per_s,
            ),
            law(
                f.wall_mu,
                f.wall_stiffness_ratio,
                f.wall_stiffness_per_s2,
                f.wall_damping_per_s,
            ),
            law(
                f.plate_mu,
                f.plate_stiffness_ratio,
                f.plate_stiffness_per_s2,
                f.plate_damping_per_s,
            ),
        ]
    }
}

/// 1-based line and column (in characters) of byte `offset` of `text`, as editors count.
fn line_and_column(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, text[line_start..offset].chars().count() + 1)
}

/// A TOML syntax error as `not valid TOML: <what>`, then the offending line with a caret
/// under the place, so that the fix is visible without opening the file.
fn syntax_message(text: &str, e: &toml::de::Error) -> String {
    let what = e.message().trim();
    let Some(span) = e.span() else {
        return format!("not valid TOML: {what}");
    };
    let (line, column) = line_and_column(text, span.start);
    let source = text.lines().nth(line - 1).unwrap_or("");
    let shown: String = source.chars().take(200).collect();
    let caret = " ".repeat(column.saturating_sub(1).min(200));
    format!(
        "not valid TOML: {what}\n  {line} | {shown}\n  {} | {caret}^",
        " ".repeat(line.to_string().len())
    )
}

/// Steps per drive cycle a scene may ask for: fewer than 4 cannot follow the sine of the
/// plate; a drive change at run time keeps dt, so its f must give a count in this range too.
pub const STEPS_PER_CYCLE: std::ops::RangeInclusive<u64> = 4..=100_000_000;

/// Applies `section.key=value`; the value is read as TOML (number, bool, string) or, failing
/// that, as a bare string (`run.integrator=verlet`).
fn apply_override(table: &mut toml::Table, spec: &str) -> Result<(), String> {
    let (key, value) = spec.split_once('=').ok_or_else(|| {
        "an override is `section.key=value`, e.g. --set plate.frequency_hz=60".to_string()
    })?;
    let key = key.trim();
    let value = value.trim();
    let parsed: toml::Value = format!("v = {value}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() != 2 || parts.iter().any(|p| p.is_empty()) {
        return Err("the key must be `section.key`, e.g. plate.frequency_hz".into());
    }
    let section = table
        .entry(parts[0].to_string())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let section = section
        .as_table_mut()
        .ok_or_else(|| format!("`{}` is not a section", parts[0]))?;
    section.insert(parts[1].to_string(), parsed);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const FIG1: &str = r#"
        [particles]
        count = 200
        polydispersity = 0.5
        [container]
        width_d0 = 20
        sides = "periodic"
        [plate]
        frequency_hz = 50
        amplitude_d0 = 0.5
        modulation = 0.5
        [contact]
        stiffness_per_s2 = 5e6
        normal_damping_per_s = 500
        shear_damping_times_frequency = 2000
        [run]
        integrator = "gear5"
        steps_per_cycle = 2000
    "#;

    #[test]
    fn a_syntax_error_names_file_line_column_and_text() {
        let text = "[plate]\nfrequency_hz = 50\namplitude_d0 = = 0.5\n";
        let e = Scene::parse(text, "s.toml", &[]).unwrap_err();
        assert_eq!(e.file, "s.toml:3:16", "{e}");
        let shown = e.to_string();
        assert!(shown.contains("amplitude_d0 = = 0.5"), "{shown}");
        assert!(shown.contains("not valid TOML"), "{shown}");
        assert_eq!(line_and_column("ab\ncd", 4), (2, 2));
        assert_eq!(line_and_column("é", 1), (1, 1));
    }

    #[test]
    fn parses_and_overrides() {
        let s = Scene::parse(
            FIG1,
            "fig1",
            &[
                "plate.frequency_hz=60".into(),
                "run.integrator=verlet".into(),
            ],
        )
        .unwrap();
        assert_eq!(s.plate.frequency_hz, 60.0);
        assert_eq!(s.run.integrator, IntegratorKind::Verlet);
        assert!((s.shear_damping_at(50.0) - 40.0).abs() < 1e-12);
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Scene::parse(FIG1, "fig1.toml", &["plate.frequncy=3".into()]).unwrap_err();
        let m = e.to_string();
        assert!(m.contains("fig1.toml") && m.contains("frequncy"), "{m}");
    }

    #[test]
    fn out_of_range_names_key_value_and_range() {
        let e = Scene::parse(FIG1, "f.toml", &["plate.modulation=1.5".into()]).unwrap_err();
        assert_eq!(e.key, "plate.modulation");
        assert_eq!(e.value, "1.5");
        assert!(e.allowed.contains("[0, 1]"), "{}", e.allowed);
        let e = Scene::parse(FIG1, "f.toml", &["particles.polydispersity=nan".into()]).unwrap_err();
        assert_eq!(e.key, "particles.polydispersity");
        let e = Scene::parse(FIG1, "f.toml", &["container.width_d0=1.5".into()]).unwrap_err();
        assert_eq!(e.key, "container.width_d0");
    }

    #[test]
    fn restitution_form_round_trips() {
        // Reading C of docs/model.md §3: Y = 5e6, γ = 500 gives e = 0.605, t_c = 1.01 ms.
        let r = ContactRates {
            stiffness: 5e6,
            normal_damping: 500.0,
        };
        let p = r.pair();
        assert!((p.restitution - 0.605).abs() < 1e-3, "{p:?}");
        assert!((p.contact_time_s - 1.01e-3).abs() < 1e-5, "{p:?}");
        let w = r.wall();
        assert!(
            (w.restitution - 0.702).abs() < 1e-3 && (w.contact_time_s - 1.41e-3).abs() < 1e-5,
            "{w:?}"
        );
        let back = ContactRates::from_pair(p.restitution, p.contact_time_s);
        assert!((back.stiffness - 5e6).abs() < 1e-6 && (back.normal_damping - 500.0).abs() < 1e-9);
        let back = ContactRates::from_wall(w.restitution, w.contact_time_s);
        assert!((back.stiffness - 5e6).abs() < 1e-6 && (back.normal_damping - 500.0).abs() < 1e-9);
        // Reading A: Y = 5e7, γ = 5000 gives e = 0.163 (pair) and 0.305 (wall).
        let a = ContactRates {
            stiffness: 5e7,
            normal_damping: 5000.0,
        };
        assert!(
            (a.pair().restitution - 0.163).abs() < 1e-3
                && (a.wall().restitution - 0.305).abs() < 1e-3
        );
    }

    #[test]
    fn bincode_round_trip() {
        let s = Scene::parse(FIG1, "fig1", &[]).unwrap();
        assert_eq!(Scene::from_bytes(&s.to_bytes()).unwrap(), s);
    }
}
