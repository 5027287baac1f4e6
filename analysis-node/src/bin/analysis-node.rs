//! `analysis-node --out DIR [--once]`: see `analysis_node::node`.

use std::process::ExitCode;

fn main() -> ExitCode {
    msgs::bus::hangup_ends_the_run();
    match analysis_node::node::main_from_env() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
