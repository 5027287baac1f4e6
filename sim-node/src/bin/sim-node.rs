//! `sim-node SCENE [--set k=v]... [--stride K] [--lossless]`: see `sim_node::node`.

use std::process::ExitCode;

fn main() -> ExitCode {
    msgs::bus::hangup_ends_the_run();
    match sim_node::node::main_from_env() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:#}");
            ExitCode::from(sim_node::node::exit_code(&e))
        }
    }
}
