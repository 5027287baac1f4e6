//! `control-cli view`: a live terminal view of a running simulation (or a replay), attached as
//! one more states subscriber. A braille canvas shows the disks, the plate and the velocity
//! field averaged over the last complete cycle; strip charts show v1, v2 and ⟨E⟩ per cycle,
//! computed from the samples the view receives (Eulerian means, as the analysis defines them).
//! A status line shows the analysis node's running result for the drive in force (v1 − v2
//! first, with its blocking error and significance; then v1, v2, ⟨E⟩), taken from the
//! results service, so the error bars seen shrinking are those of the analysis.
//!
//! Keys: `f` / `F` lower / raise f, `a` / `A` lower / raise A0, `p` or space pause / resume,
//! `q` or Esc quit. The changes go through the control service, as `control-cli param set`.
//!
//! A view is a normal subscriber: on a `--lossless` simulation it paces the run when the
//! terminal cannot keep up; in the default mode it drops samples instead (shown as `lost`).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use analysis_node::Regions;
use clap::Args;
use msgs::bus::{self, Bus};
use msgs::control::{Command, Param, RunState};
use msgs::{ParticleState, Scene, StepHeader};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind};
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Style};
use ratatui::symbols::Marker;
use ratatui::text::Line as TextLine;
use ratatui::widgets::canvas::{Canvas, Circle, Line};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType, Paragraph};
use ratatui::Frame;

use crate::commands::{BusOptions, CliError, SimClient, SteerOptions, EXIT_ERROR};
use crate::topic::attach;

#[derive(Debug, Clone, Args)]
pub struct ViewArgs {
    /// Screen refreshes per second.
    #[arg(long, default_value_t = 20.0, value_parser = crate::args::positive)]
    pub fps: f64,
    /// Step of the `f` / `F` keys, Hz.
    #[arg(long, default_value_t = 1.0)]
    pub f_step: f64,
    /// Step of the `a` / `A` keys, d0.
    #[arg(long, default_value_t = 0.05)]
    pub a0_step: f64,
    /// Cycles the strip charts keep.
    #[arg(long, default_value_t = 100)]
    pub history: usize,
    #[command(flatten)]
    pub bus: SteerOptions,
}

/// Field bins per d0 (coarser than the analysis: a terminal has few dots).
const BIN_D0: f64 = 2.0;

/// Everything the view shows, fed one sample at a time; drawing needs no bus.
pub struct ViewState {
    scene: Scene,
    regions: Regions,
    d0: f64,
    width: f64,
    /// Top of the canvas, d0.
    top: f64,
    last: Option<(StepHeader, Vec<ParticleState>)>,
    cycle: Option<u64>,
    /// Centre vy, centre count, edge vy, edge count, Σ (d/d0)² v², samples.
    sums: [f64; 6],
    /// (cycle, v1 mm/s, v2 mm/s, ⟨E⟩).
    pub history: VecDeque<(f64, f64, f64, f64)>,
    keep: usize,
    bins: (usize, usize),
    /// Σ vx, Σ vy, count per bin over the open cycle, and the means of the last closed one.
    field_sums: Vec<[f64; 3]>,
    field: Vec<(f64, f64)>,
    pub received: u64,
    pub lost: u64,
    expected: Option<u64>,
    pub message: String,
    pub state: Option<RunState>,
    pub publisher_gone: bool,
    /// The newest analysis report of the drive revision in force.
    pub result: Option<bus::CycleReport>,
}

impl ViewState {
    pub fn new(scene: &Scene, keep: usize) -> ViewState {
        let d0 = scene.d0();
        let width_d0 = scene.container.width_d0;
        let rows = (scene.particles.count as f64 / width_d0.max(1.0)).ceil();
        let top = scene
            .container
            .lid_height_d0
            .unwrap_or(rows * 1.6 + 6.0 + 2.0 * scene.plate.amplitude_d0);
        let bins = (
            ((width_d0 / BIN_D0).ceil() as usize).max(1),
            ((top / BIN_D0).ceil() as usize).max(1),
        );
        ViewState {
            scene: scene.clone(),
            regions: Regions::for_scene(scene),
            d0,
            width: scene.width(),
            top,
            last: None,
            cycle: None,
            sums: [0.0; 6],
            history: VecDeque::new(),
            keep: keep.max(2),
            bins,
            field_sums: vec![[0.0; 3]; bins.0 * bins.1],
            field: vec![(0.0, 0.0); bins.0 * bins.1],
            received: 0,
            lost: 0,
            expected: None,
            message: String::new(),
            state: None,
            publisher_gone: false,
            result: None,
        }
    }

    pub fn header(&self) -> Option<&StepHeader> {
        self.last.as_ref().map(|(h, _)| h)
    }

    /// Takes one sample; `keep_state`: also keep its particles for drawing (the newest one
    /// drawn per frame is enough).
    pub fn push(&mut self, header: &StepHeader, particles: &[ParticleState], keep_state: bool) {
        self.received += 1;
        if let Some(e) = self.expected {
            self.lost += header.sequence.saturating_sub(e);
        }
        self.expected = Some(header.sequence + 1);
        if self.cycle.is_some_and(|c| c != header.cycle) {
            self.close_cycle();
        }
        self.cycle = Some(header.cycle);
        let d0 = self.d0;
        let (nx, ny) = self.bins;
        for p in particles {
            let centre = self.regions.in_centre(p.x);
            let edge = self.regions.in_edge(p.x);
            if centre {
                self.sums[0] += p.vy;
                self.sums[1] += 1.0;
            }
            if edge {
                self.sums[2] += p.vy;
                self.sums[3] += 1.0;
            }
            let m = (p.diameter / d0).powi(2);
            self.sums[4] += m * (p.vx * p.vx + p.vy * p.vy);
            let bx = ((p.x / d0 / BIN_D0).floor().max(0.0) as usize).min(nx - 1);
            let by = (p.y / d0 / BIN_D0).floor();
            if by >= 0.0 && (by as usize) < ny {
                let b = &mut self.field_sums[by as usize * nx + bx];
                b[0] += p.vx;
                b[1] += p.vy;
                b[2] += 1.0;
            }
        }
        self.sums[5] += 1.0;
        if keep_state || self.last.is_none() {
            self.push_state_only(header, particles);
        }
    }

    fn close_cycle(&mut self) {
        let [cv, cn, ev, en, e2, n] = self.sums;
        if n > 0.0 {
            let nan = f64::NAN;
            let v1 = if cn > 0.0 { cv / cn * 1e3 } else { nan };
            let v2 = if en > 0.0 { ev / en * 1e3 } else { nan };
            let cycle = self.cycle.unwrap_or(0) as f64;
            self.history.push_back((cycle, v1, v2, 0.5 * e2 / n));
            while self.history.len() > self.keep {
                self.history.pop_front();
            }
        }
        self.sums = [0.0; 6];
        for (shown, sums) in self.field.iter_mut().zip(self.field_sums.iter_mut()) {
            *shown = if sums[2] > 0.0 {
                (sums[0] / sums[2], sums[1] / sums[2])
            } else {
                (0.0, 0.0)
            };
            *sums = [0.0; 3];
        }
    }

    pub fn draw(&self, frame: &mut Frame) {
        let area = frame.area();
        let rows = Layout::default()
            .direction(Direction::Vertical)
            .constraints([
                Constraint::Length(3),
                Constraint::Min(8),
                Constraint::Length(10),
            ])
            .split(area);
        frame.render_widget(Paragraph::new(self.status_lines()), rows[0]);
        self.draw_bed(frame, rows[1]);
        let charts = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Percentage(60), Constraint::Percentage(40)])
            .split(rows[2]);
        self.draw_charts(frame, charts[0], charts[1]);
    }

    fn status_lines(&self) -> Vec<TextLine<'static>> {
        let state = match (self.publisher_gone, self.state) {
            (true, _) => "publisher gone",
            (_, Some(RunState::Paused)) => "paused",
            (_, Some(RunState::Stopping)) => "stopping",
            _ => "running",
        };
        let first = match self.header() {
            Some(h) => format!(
                "{}  step {}  t {:.4} s  cycle {}  f = {} Hz  A0 = {:.3} d0  B = {}  {}  received {} lost {}",
                self.scene.scene.name,
                h.step,
                h.time,
                h.cycle,
                h.frequency,
                h.amplitude / self.d0,
                h.modulation,
                state,
                self.received,
                self.lost
            ),
            None => format!("{}: waiting for samples", self.scene.scene.name),
        };
        let second = format!(
            "keys: f/F f∓  a/A A0∓  p pause/resume  q quit   {}",
            self.message
        );
        let third = match (&self.result, self.header()) {
            (Some(r), Some(h)) if r.drive_revision == h.drive_revision => format!(
                "analysis, epoch {} ({}/{} cycles{}): {}",
                r.epoch,
                r.cycles_measured,
                r.measure_cycles,
                if r.ready != 0 { "" } else { ", not ready" },
                crate::topic::report_means(r)
            ),
            _ => "analysis: no result for this drive yet (relaxing, or no analysis-node)".into(),
        };
        vec![
            TextLine::from(first),
            TextLine::from(third),
            TextLine::from(second),
        ]
    }

    fn draw_bed(&self, frame: &mut Frame, area: Rect) {
        let width_d0 = self.width / self.d0;
        let amplitude = self.scene.plate.amplitude_d0 * (1.0 + self.scene.plate.modulation);
        let bottom = -amplitude - 1.0;
        let top = self.top;
        let d0 = self.d0;
        let (nx, ny) = self.bins;
        // Velocity lines: a bin's mean velocity, scaled so the fastest spans a bin.
        let vmax = self
            .field
            .iter()
            .map(|(vx, vy)| (vx * vx + vy * vy).sqrt())
            .fold(0.0, f64::max);
        let canvas = Canvas::default()
            .block(
                Block::default()
                    .borders(Borders::ALL)
                    .title("disks, plate, velocity averaged over the last cycle"),
            )
            .marker(Marker::Braille)
            .x_bounds([0.0, width_d0])
            .y_bounds([bottom, top])
            .paint(|ctx| {
                if let Some((h, particles)) = &self.last {
                    let steps = 80;
                    let mut prev = None;
                    for i in 0..=steps {
                        let x = width_d0 * i as f64 / steps as f64;
                        let z = h.plate_height(x * d0, self.width) / d0;
                        if let Some((px, pz)) = prev {
                            ctx.draw(&Line {
                                x1: px,
                                y1: pz,
                                x2: x,
                                y2: z,
                                color: Color::Gray,
                            });
                        }
                        prev = Some((x, z));
                    }
                    ctx.layer();
                    for p in particles {
                        ctx.draw(&Circle {
                            x: p.x / d0,
                            y: p.y / d0,
                            radius: p.diameter / d0 / 2.0,
                            color: if p.vy > 0.0 {
                                Color::LightRed
                            } else {
                                Color::LightBlue
                            },
                        });
                    }
                }
                if vmax > 0.0 {
                    ctx.layer();
                    let scale = BIN_D0 / vmax;
                    for by in 0..ny {
                        for bx in 0..nx {
                            let (vx, vy) = self.field[by * nx + bx];
                            if vx == 0.0 && vy == 0.0 {
                                continue;
                            }
                            let x = (bx as f64 + 0.5) * BIN_D0;
                            let y = (by as f64 + 0.5) * BIN_D0;
                            ctx.draw(&Line {
                                x1: x,
                                y1: y,
                                x2: x + vx * scale,
                                y2: y + vy * scale,
                                color: Color::Yellow,
                            });
                        }
                    }
                }
            });
        frame.render_widget(canvas, area);
    }

    fn draw_charts(&self, frame: &mut Frame, left: Rect, right: Rect) {
        let v1: Vec<(f64, f64)> = self
            .history
            .iter()
            .filter(|p| p.1.is_finite())
            .map(|p| (p.0, p.1))
            .collect();
        let v2: Vec<(f64, f64)> = self
            .history
            .iter()
            .filter(|p| p.2.is_finite())
            .map(|p| (p.0, p.2))
            .collect();
        let e: Vec<(f64, f64)> = self.history.iter().map(|p| (p.0, p.3)).collect();
        let (c0, c1) = match (self.history.front(), self.history.back()) {
            (Some(a), Some(b)) if b.0 > a.0 => (a.0, b.0),
            (Some(a), _) => (a.0 - 1.0, a.0 + 1.0),
            _ => (0.0, 1.0),
        };
        let range = |values: &mut dyn Iterator<Item = f64>| {
            let (lo, hi) = values
                .filter(|v| v.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(v), hi.max(v))
                });
            if lo.is_finite() && hi > lo {
                let pad = 0.1 * (hi - lo);
                [lo - pad, hi + pad]
            } else if lo.is_finite() {
                [lo - 1.0, lo + 1.0]
            } else {
                [-1.0, 1.0]
            }
        };
        let v_range = range(&mut v1.iter().chain(v2.iter()).map(|p| p.1));
        let e_range = range(&mut e.iter().map(|p| p.1));
        let label = |v: f64| format!("{v:.3}");
        let chart = Chart::new(vec![
            Dataset::default()
                .name("v1 (centre)")
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(Color::LightRed))
                .data(&v1),
            Dataset::default()
                .name("v2 (edge)")
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(Color::LightBlue))
                .data(&v2),
        ])
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title("v1, v2 per cycle (mm/s)"),
        )
        .x_axis(
            Axis::default()
                .bounds([c0, c1])
                .labels([label(c0), label(c1)]),
        )
        .y_axis(
            Axis::default()
                .bounds(v_range)
                .labels([label(v_range[0]), label(v_range[1])]),
        );
        frame.render_widget(chart, left);
        let chart = Chart::new(vec![Dataset::default()
            .name("<E>")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Green))
            .data(&e)])
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title("<E> per cycle (m0 m²/s²)"),
        )
        .x_axis(Axis::default().bounds([c0, c1]))
        .y_axis(
            Axis::default()
                .bounds(e_range)
                .labels([format!("{:.2e}", e_range[0]), format!("{:.2e}", e_range[1])]),
        );
        frame.render_widget(chart, right);
    }
}

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Action {
    Quit,
    TogglePause,
    Frequency(f64),
    Amplitude(f64),
}

fn action(code: KeyCode, args: &ViewArgs) -> Option<Action> {
    match code {
        KeyCode::Char('q') | KeyCode::Esc => Some(Action::Quit),
        KeyCode::Char('p') | KeyCode::Char(' ') => Some(Action::TogglePause),
        KeyCode::Char('f') => Some(Action::Frequency(-args.f_step)),
        KeyCode::Char('F') => Some(Action::Frequency(args.f_step)),
        KeyCode::Char('a') => Some(Action::Amplitude(-args.a0_step)),
        KeyCode::Char('A') => Some(Action::Amplitude(args.a0_step)),
        _ => None,
    }
}

/// Sends what a key asked for; returns the line to show.
fn apply(
    client: &mut Option<SimClient>,
    options: &BusOptions,
    view: &mut ViewState,
    wanted: &mut Option<(f64, f64)>,
    a: Action,
) -> String {
    if client.is_none() {
        match SimClient::connect(options) {
            Ok(c) => *client = Some(c),
            Err(e) => return e.to_string(),
        }
    }
    let Some(c) = client.as_ref() else {
        return String::new();
    };
    let status = match c.request(Command::Status, 0.0) {
        Ok(r) => r,
        Err(e) => {
            *client = None;
            return e.to_string();
        }
    };
    // The values asked for last (A0 waits for a zero of sin φ, so the header lags).
    let (f, a0) = wanted.unwrap_or((status.frequency, status.amplitude / status.d0));
    let (command, value, shown) = match a {
        Action::TogglePause => {
            if status.run_state() == Some(RunState::Paused) {
                (Command::Resume, 0.0, "resume".to_string())
            } else {
                (Command::Pause, 0.0, "pause".to_string())
            }
        }
        Action::Frequency(d) => {
            let v = f + d;
            if let Err(m) = Param::Frequency.check(v) {
                return m;
            }
            (Command::SetFrequency, v, format!("f = {v} Hz"))
        }
        Action::Amplitude(d) => {
            let v = ((a0 + d) * 1e6).round() / 1e6;
            if let Err(m) = Param::Amplitude.check(v) {
                return m;
            }
            (
                Command::SetAmplitude,
                Param::Amplitude.to_si(v, status.d0),
                format!("A0 = {v} d0"),
            )
        }
        Action::Quit => return String::new(),
    };
    match c.request(command, value) {
        Ok(r) if r.accepted() => {
            view.state = r.run_state();
            match a {
                Action::Frequency(_) => *wanted = Some((value, a0)),
                Action::Amplitude(_) => *wanted = Some((f, value / status.d0)),
                _ => {}
            }
            format!("{shown}: accepted, effective at step {}", r.effective_step)
        }
        Ok(r) => format!("{shown}: refused: {}", r.reason()),
        Err(e) => e.to_string(),
    }
}

pub fn run(args: ViewArgs) -> Result<i32, CliError> {
    let options = BusOptions {
        prefix: args.bus.prefix.clone(),
        timeout: args.bus.timeout,
        json: false,
        format: None,
    };
    let prefix = bus::resolve_prefix(options.prefix.as_deref());
    let bus = Bus::new("control-cli-view", &prefix)?;
    let wait = Some(crate::args::duration(options.timeout));
    let Some(attached) = attach(&bus, wait)? else {
        return Ok(0);
    };
    let mut view = ViewState::new(&attached.scene, args.history);
    let results_service = bus.results()?;
    let results = results_service
        .subscriber_builder()
        .create()
        .map_err(|e| CliError::new(EXIT_ERROR, bus.port_err(bus::names::RESULTS, e).to_string()))?;
    let mut client: Option<SimClient> = None;
    let mut wanted = None;
    let mut terminal = ratatui::try_init()
        .map_err(|e| CliError::new(EXIT_ERROR, format!("cannot use the terminal: {e}")))?;
    let frame_time = Duration::from_secs_f64(1.0 / args.fps.clamp(0.5, 120.0));
    let result = (|| -> Result<(), CliError> {
        use iceoryx2::prelude::PortFactory;
        use msgs::bus::iceoryx2;
        let mut last_check = Instant::now();
        loop {
            let started = Instant::now();
            // Take what arrived, keep the newest state for drawing; bounded so keys stay live.
            let mut newest = None;
            while started.elapsed() < frame_time / 2 {
                let Some(sample) = attached
                    .subscriber
                    .receive()
                    .map_err(|e| CliError::new(EXIT_ERROR, format!("{e:?}")))?
                else {
                    break;
                };
                view.push(sample.user_header(), sample.payload(), false);
                newest = Some(sample);
            }
            if let Some(sample) = newest {
                view.push_state_only(sample.user_header(), sample.payload());
            }
            while let Ok(Some(report)) = results.receive() {
                let r = *report.payload();
                // The newest report of the newest epoch (several analysis nodes may report).
                if view.result.is_none_or(|old| {
                    (r.drive_revision, r.cycles_measured)
                        >= (old.drive_revision, old.cycles_measured)
                }) {
                    view.result = Some(r);
                }
            }
            if last_check.elapsed() > Duration::from_millis(200) {
                last_check = Instant::now();
                bus.cleanup_dead_nodes();
                view.publisher_gone = attached.states.dynamic_config().number_of_publishers() == 0
                    && view.received > 0;
            }
            terminal
                .draw(|f| view.draw(f))
                .map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?;
            let left = frame_time.saturating_sub(started.elapsed());
            if event::poll(left).map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))? {
                if let Event::Key(key) =
                    event::read().map_err(|e| CliError::new(EXIT_ERROR, e.to_string()))?
                {
                    if key.kind == KeyEventKind::Press {
                        match action(key.code, &args) {
                            Some(Action::Quit) => return Ok(()),
                            Some(a) => {
                                view.message =
                                    apply(&mut client, &options, &mut view, &mut wanted, a);
                            }
                            None => {}
                        }
                    }
                }
            }
            if bus.termination_requested() {
                return Ok(());
            }
        }
    })();
    ratatui::restore();
    result.map(|_| 0)
}

impl ViewState {
    /// Keeps a sample's particles for drawing without counting it again.
    fn push_state_only(&mut self, header: &StepHeader, particles: &[ParticleState]) {
        match &mut self.last {
            Some((h, p)) => {
                *h = *header;
                p.clear();
                p.extend_from_slice(particles);
            }
            None => self.last = Some((*header, particles.to_vec())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn scene() -> Scene {
        Scene::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/fig1b.toml"),
            &[],
        )
        .unwrap()
    }

    #[test]
    fn draws_disks_in_braille_and_a_strip_chart_per_cycle() {
        let scene = scene();
        let d0 = scene.d0();
        let mut view = ViewState::new(&scene, 50);
        let n = scene.particles.count as usize;
        let per_row = scene.container.width_d0 as usize;
        for step in 0..40u64 {
            let header = StepHeader {
                step,
                sequence: step,
                cycle: step / 10,
                phase: step as f64 * 0.6,
                frequency: 50.0,
                amplitude: scene.amplitude(),
                modulation: scene.plate.modulation,
                time: step as f64 * 1e-3,
                ..Default::default()
            };
            let particles: Vec<ParticleState> = (0..n)
                .map(|i| {
                    let x = ((i % per_row) as f64 + 0.5) * d0;
                    ParticleState {
                        x,
                        y: ((i / per_row) as f64 + 0.6) * d0,
                        vx: 0.0,
                        // Up in the centre, down at the edges.
                        vy: if view.regions.in_centre(x) {
                            3e-3
                        } else {
                            -2e-3
                        },
                        x_unwrapped: x,
                        diameter: d0,
                    }
                })
                .collect();
            view.push(&header, &particles, true);
        }
        assert_eq!(view.history.len(), 3, "three closed cycles");
        let (_, v1, v2, e) = view.history[0];
        assert!((v1 - 3.0).abs() < 1e-9, "{v1}");
        assert!(v2 < 0.0 && e > 0.0);
        let mut terminal = Terminal::new(TestBackend::new(120, 40)).unwrap();
        terminal.draw(|f| view.draw(f)).unwrap();
        let buffer = terminal.backend().buffer().clone();
        let text: String = buffer.content().iter().map(|c| c.symbol()).collect();
        assert!(text.contains("f = 50 Hz"), "status line");
        assert!(text.contains("v1, v2 per cycle"));
        let braille = text
            .chars()
            .filter(|c| ('\u{2801}'..='\u{28ff}').contains(c))
            .count();
        assert!(braille > 100, "{braille} braille cells");
    }

    #[test]
    fn tiny_and_empty_terminals_do_not_panic() {
        let scene = scene();
        let view = ViewState::new(&scene, 10);
        for (w, h) in [(1, 1), (20, 6), (40, 12), (300, 90)] {
            let mut terminal = Terminal::new(TestBackend::new(w, h)).unwrap();
            terminal.draw(|f| view.draw(f)).unwrap();
        }
    }

    #[test]
    fn lost_samples_are_counted() {
        let scene = scene();
        let mut view = ViewState::new(&scene, 10);
        for seq in [0u64, 1, 5, 6] {
            let h = StepHeader {
                sequence: seq,
                step: seq,
                ..Default::default()
            };
            view.push(&h, &[], false);
        }
        assert_eq!((view.received, view.lost), (4, 3));
    }
}
