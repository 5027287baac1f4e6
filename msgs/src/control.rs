//! Control requests (control-cli -> sim-node) and their replies, as plain data.
//!
//! A command travels as a `u32` code, not as a Rust enum: a byte pattern written by another
//! process (another version, a bug) must be refused with a reason, and reading an invalid
//! enum discriminant would be undefined behaviour.

#[cfg(feature = "bus")]
use iceoryx2::prelude::ZeroCopySend;
use std::fmt;

/// What a [`ControlRequest`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Command {
    /// Reply with the state of the run; changes nothing.
    Status = 1,
    /// f, Hz. Phase continuous, applied at once.
    SetFrequency = 2,
    /// A0, m. Applied at the next zero of sin φ (the plate position stays continuous).
    SetAmplitude = 3,
    /// B. Applied at the next zero of sin φ.
    SetModulation = 4,
    Pause = 5,
    Resume = 6,
    /// End the run cleanly (as SIGTERM does).
    Stop = 7,
}

impl Command {
    pub const ALL: [Command; 7] = [
        Command::Status,
        Command::SetFrequency,
        Command::SetAmplitude,
        Command::SetModulation,
        Command::Pause,
        Command::Resume,
        Command::Stop,
    ];

    pub fn from_code(code: u32) -> Option<Command> {
        Command::ALL.into_iter().find(|c| *c as u32 == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            Command::Status => "status",
            Command::SetFrequency => "set f",
            Command::SetAmplitude => "set A0",
            Command::SetModulation => "set B",
            Command::Pause => "pause",
            Command::Resume => "resume",
            Command::Stop => "stop",
        }
    }
}

/// One request on the control service.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend))]
#[cfg_attr(feature = "bus", type_name("granular.ControlRequest.v1"))]
pub struct ControlRequest {
    /// A [`Command`] code.
    pub command: u32,
    pub reserved: u32,
    /// The new value of a set command in SI units (Hz, m, dimensionless B); ignored otherwise.
    pub value: f64,
}

impl ControlRequest {
    pub fn new(command: Command, value: f64) -> Self {
        ControlRequest {
            command: command as u32,
            reserved: 0,
            value,
        }
    }
}

/// Whether the simulation did what was asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ReplyStatus {
    Accepted = 0,
    /// Out of range, or would break the step's stability bound; `reason` says which.
    Refused = 1,
    /// The command code is not known to this simulation (another version?).
    UnknownCommand = 2,
}

/// The run state in a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RunState {
    Running = 0,
    Paused = 1,
    Stopping = 2,
}

impl RunState {
    pub fn from_code(code: u32) -> Option<RunState> {
        [RunState::Running, RunState::Paused, RunState::Stopping]
            .into_iter()
            .find(|s| *s as u32 == code)
    }
}

/// Capacity of [`ControlReply::reason`], bytes of UTF-8.
pub const REASON_LEN: usize = 240;

/// The answer to every request: the outcome plus a snapshot of the run after it.
#[repr(C)]
#[derive(Clone, Copy, PartialEq)]
#[cfg_attr(feature = "bus", derive(ZeroCopySend))]
#[cfg_attr(feature = "bus", type_name("granular.ControlReply.v1"))]
pub struct ControlReply {
    /// A [`ReplyStatus`] code.
    pub status: u32,
    /// The request's command code, echoed.
    pub command: u32,
    /// For an accepted set: the first step integrated with the new value (the header of
    /// that step's sample carries it). Otherwise the current step.
    pub effective_step: u64,
    /// Steps completed when the reply was written.
    pub step: u64,
    /// A [`RunState`] code.
    pub state: u32,
    pub reserved: u32,
    /// Drive now in force: f (Hz), A0 (m), B.
    pub frequency: f64,
    pub amplitude: f64,
    pub modulation: f64,
    /// Drive revision now in force (a pending A0/B change is counted once applied).
    pub drive_revision: u64,
    pub particle_count: u64,
    /// Simulated time (s) and plate phase φ (rad) at `step`.
    pub time: f64,
    pub phase: f64,
    /// d0 (m), so a client can give A0 in units of d0.
    pub d0: f64,
    pub time_step: f64,
    pub scene_id: u64,
    /// Samples published so far.
    pub samples_sent: u64,
    /// Why a request was refused (UTF-8, zero padded); empty when accepted.
    pub reason: [u8; REASON_LEN],
}

impl Default for ControlReply {
    fn default() -> Self {
        ControlReply {
            status: ReplyStatus::Accepted as u32,
            command: 0,
            effective_step: 0,
            step: 0,
            state: RunState::Running as u32,
            reserved: 0,
            frequency: 0.0,
            amplitude: 0.0,
            modulation: 0.0,
            drive_revision: 0,
            particle_count: 0,
            time: 0.0,
            phase: 0.0,
            d0: 0.0,
            time_step: 0.0,
            scene_id: 0,
            samples_sent: 0,
            reason: [0; REASON_LEN],
        }
    }
}

impl ControlReply {
    /// Stores `text`, cut at a character boundary to fit.
    pub fn set_reason(&mut self, text: &str) {
        let mut end = text.len().min(REASON_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.reason = [0; REASON_LEN];
        self.reason[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    pub fn reason(&self) -> String {
        let end = self
            .reason
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(REASON_LEN);
        String::from_utf8_lossy(&self.reason[..end]).into_owned()
    }

    pub fn status(&self) -> Option<ReplyStatus> {
        [
            ReplyStatus::Accepted,
            ReplyStatus::Refused,
            ReplyStatus::UnknownCommand,
        ]
        .into_iter()
        .find(|s| *s as u32 == self.status)
    }

    pub fn accepted(&self) -> bool {
        self.status() == Some(ReplyStatus::Accepted)
    }

    pub fn run_state(&self) -> Option<RunState> {
        RunState::from_code(self.state)
    }
}

impl fmt::Debug for ControlReply {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ControlReply")
            .field("status", &self.status())
            .field("command", &Command::from_code(self.command))
            .field("effective_step", &self.effective_step)
            .field("step", &self.step)
            .field("state", &self.run_state())
            .field("frequency", &self.frequency)
            .field("amplitude", &self.amplitude)
            .field("modulation", &self.modulation)
            .field("drive_revision", &self.drive_revision)
            .field("reason", &self.reason())
            .finish_non_exhaustive()
    }
}

/// A drive parameter the operator can read and set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    /// f, Hz.
    Frequency,
    /// A0; given in d0 (as in the scene), sent in m.
    Amplitude,
    /// B, dimensionless.
    Modulation,
}

impl Param {
    pub const ALL: [Param; 3] = [Param::Frequency, Param::Amplitude, Param::Modulation];

    /// Accepts the paper's symbols and the scene's key names.
    pub fn parse(name: &str) -> Option<Param> {
        match name {
            "f" | "frequency" | "frequency_hz" => Some(Param::Frequency),
            "A0" | "a0" | "amplitude" | "amplitude_d0" => Some(Param::Amplitude),
            "B" | "b" | "modulation" => Some(Param::Modulation),
            _ => None,
        }
    }

    pub fn symbol(self) -> &'static str {
        match self {
            Param::Frequency => "f",
            Param::Amplitude => "A0",
            Param::Modulation => "B",
        }
    }

    pub fn unit(self) -> &'static str {
        match self {
            Param::Frequency => "Hz",
            Param::Amplitude => "d0",
            Param::Modulation => "",
        }
    }

    pub fn command(self) -> Command {
        match self {
            Param::Frequency => Command::SetFrequency,
            Param::Amplitude => Command::SetAmplitude,
            Param::Modulation => Command::SetModulation,
        }
    }

    /// The range the scene file accepts for this parameter, in the operator's units; the
    /// simulation adds its own stability check on top.
    pub fn range(self) -> (f64, f64, &'static str) {
        match self {
            Param::Frequency => (0.0, 1e5, "(0, 100000] Hz"),
            Param::Amplitude => (0.0, 1e3, "[0, 1000] d0"),
            Param::Modulation => (0.0, 1.0, "[0, 1]"),
        }
    }

    /// Range check before sending, in the operator's units.
    pub fn check(self, value: f64) -> Result<(), String> {
        let (lo, hi, text) = self.range();
        let lo_ok = if self == Param::Frequency {
            value > lo
        } else {
            value >= lo
        };
        if value.is_finite() && lo_ok && value <= hi {
            Ok(())
        } else {
            Err(format!(
                "{} = {value} is out of range: allowed {text}",
                self.symbol()
            ))
        }
    }

    /// The value in force, in the operator's units, from a reply.
    pub fn read(self, reply: &ControlReply) -> f64 {
        match self {
            Param::Frequency => reply.frequency,
            Param::Amplitude => reply.amplitude / reply.d0,
            Param::Modulation => reply.modulation,
        }
    }

    /// Operator's units -> the SI value a request carries.
    pub fn to_si(self, value: f64, d0: f64) -> f64 {
        match self {
            Param::Amplitude => value * d0,
            _ => value,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_unknown_is_none() {
        for c in Command::ALL {
            assert_eq!(Command::from_code(c as u32), Some(c));
        }
        assert_eq!(Command::from_code(0), None);
        assert_eq!(Command::from_code(99), None);
    }

    #[test]
    fn reason_is_cut_at_a_char_boundary() {
        let mut r = ControlReply::default();
        let long = "γ".repeat(REASON_LEN);
        r.set_reason(&long);
        assert!(r.reason().len() <= REASON_LEN && r.reason().starts_with("γγ"));
        r.set_reason("too fast");
        assert_eq!(r.reason(), "too fast");
    }

    #[test]
    fn ranges_match_the_scene() {
        assert!(Param::Frequency.check(0.0).is_err());
        assert!(Param::Frequency.check(50.0).is_ok());
        assert!(Param::Modulation.check(1.5).unwrap_err().contains("[0, 1]"));
        assert!(Param::Amplitude.check(f64::NAN).is_err());
    }
}
