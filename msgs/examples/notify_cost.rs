//! What one wake-up costs the publisher, and what a termination check costs: why the
//! simulation notifies its subscribers at most about once a millisecond, never per sample.
//!
//! `cargo run --release -p msgs --example notify_cost`

use std::time::Instant;

use msgs::bus::{self, Bus};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let prefix = format!("notifycost{}_", std::process::id());
    let result = measure(&prefix);
    bus::remove_prefix_files(&prefix)?;
    result
}

fn measure(prefix: &str) -> Result<(), Box<dyn std::error::Error>> {
    let bus = Bus::new("notify-cost", prefix)?;
    let wake = bus.wake()?;
    let notifier = wake.notifier_builder().create()?;
    let listener = wake.listener_builder().create()?;
    let n = 20_000;
    for listening in [false, true] {
        let started = Instant::now();
        for _ in 0..n {
            notifier.notify()?;
            if listening {
                listener.try_wait(|_| {})?;
            }
        }
        let each = started.elapsed().as_secs_f64() / n as f64;
        println!(
            "notify{}: {:.2} µs",
            if listening { " + try_wait" } else { "" },
            each * 1e6
        );
    }
    let started = Instant::now();
    for _ in 0..n {
        let _ = bus.termination_requested();
    }
    println!(
        "termination check: {:.2} µs",
        started.elapsed().as_secs_f64() / n as f64 * 1e6
    );
    Ok(())
}
