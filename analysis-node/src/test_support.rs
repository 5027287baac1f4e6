//! Scenes and samples with known answers for the unit tests.

use crate::cycles::Snapshot;
use crate::displacement::{Displacement, DisplacementSet};
use msgs::{ParticleState, Scene, StepHeader};

/// The Fig. 1 scene (L = 20 d0, periodic, N as given), 100 steps per cycle at 50 Hz.
pub(crate) fn scene(count: u64, sides: &str, relax: u64, measure: u64) -> Scene {
    scene_of_width(count, sides, 20.0, relax, measure)
}

/// [`scene`] with another width L / d0.
pub(crate) fn scene_of_width(
    count: u64,
    sides: &str,
    width_d0: f64,
    relax: u64,
    measure: u64,
) -> Scene {
    let text = format!(
        r#"
        [particles]
        count = {count}
        polydispersity = 0.5
        [container]
        width_d0 = {width_d0}
        sides = "{sides}"
        [plate]
        frequency_hz = 50
        amplitude_d0 = 0.5
        modulation = 0.5
        [contact]
        stiffness_per_s2 = 5e6
        normal_damping_per_s = 500
        [run]
        integrator = "verlet"
        steps_per_cycle = 100
        relax_cycles = {relax}
        measure_cycles = {measure}
        "#
    );
    Scene::parse(&text, "test", &[]).expect("test scene is valid")
}

/// Steps per cycle of [`scene`].
pub(crate) const STEPS_PER_CYCLE: u64 = 100;

/// The header of the state after `step` steps of [`scene`] (phase 0 at step 0).
pub(crate) fn header(scene: &Scene, step: u64) -> StepHeader {
    let dt = scene.time_step();
    let f = scene.plate.frequency_hz;
    let phase = std::f64::consts::TAU * step as f64 / STEPS_PER_CYCLE as f64;
    StepHeader {
        step,
        time: step as f64 * dt,
        phase,
        frequency: f,
        amplitude: scene.amplitude(),
        modulation: scene.plate.modulation,
        cycle: step / STEPS_PER_CYCLE,
        sequence: step,
        scene_id: scene.id(),
        drive_revision: 0,
        particle_count: scene.particles.count,
        time_step: dt,
    }
}

pub(crate) fn particle(x: f64, y: f64, vx: f64, vy: f64, diameter: f64) -> ParticleState {
    ParticleState {
        x,
        y,
        vx,
        vy,
        x_unwrapped: x,
        diameter,
    }
}

/// Counts the heap allocations of the current thread, so a test can prove that a hot path
/// allocates nothing.
pub(crate) mod allocations {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    pub(crate) struct Counting;

    thread_local! {
        static COUNT: Cell<u64> = const { Cell::new(0) };
    }

    // SAFETY: every call is forwarded unchanged to the system allocator.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            COUNT.with(|c| c.set(c.get() + 1));
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            COUNT.with(|c| c.set(c.get() + 1));
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// Allocations made by this thread so far.
    pub(crate) fn count() -> u64 {
        COUNT.with(|c| c.get())
    }
}

/// Two convection cells in a periodic box of 20 d0: up in the centre, down at the edges.
pub(crate) fn cells(d0: f64) -> DisplacementSet {
    let mut particles = vec![];
    for row in 0..10 {
        for col in 0..20 {
            let x = (col as f64 + 0.5 + 0.5 * (row % 2) as f64) * d0;
            let y = (0.5 + row as f64 * 0.87 + 0.5) * d0;
            let phase = std::f64::consts::TAU * x / (20.0 * d0);
            particles.push(Displacement {
                x0: x % (20.0 * d0),
                y0: y,
                dx: 1.2 * d0 * phase.sin() * (y / d0 / 10.0 - 0.5),
                dy: -1.2 * d0 * phase.cos() * (1.0 - (2.0 * y / d0 / 10.0 - 1.0).powi(2)),
                diameter: d0 * (0.75 + 0.5 * ((row * 20 + col) % 7) as f64 / 6.0),
            });
        }
    }
    DisplacementSet {
        cycles: 15,
        start_step: 0,
        end_step: 30_000,
        duration: 0.15,
        particles,
    }
}

/// The cells' particles at rest, a little above where they started.
pub(crate) fn snapshot(d0: f64) -> Snapshot {
    let particles = cells(d0)
        .particles
        .iter()
        .map(|d| ParticleState {
            x: d.x0,
            y: d.y0 + 0.2 * d0,
            x_unwrapped: d.x0,
            diameter: d.diameter,
            ..Default::default()
        })
        .collect();
    let header = StepHeader {
        amplitude: 0.5 * d0,
        modulation: 0.5,
        phase: 1.0,
        ..Default::default()
    };
    Snapshot { header, particles }
}
