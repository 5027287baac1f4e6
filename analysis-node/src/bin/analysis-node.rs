//! `analysis-node --out DIR [--once]`: see `analysis_node::node`.

fn main() {
    msgs::bus::hangup_ends_the_run();
    if let Err(e) = analysis_node::node::main_from_env() {
        eprintln!("Error: {e:#}");
        std::process::exit(1);
    }
}
