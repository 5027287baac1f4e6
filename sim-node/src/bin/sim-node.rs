//! `sim-node SCENE [--set k=v]... [--stride K] [--lossless]`: see `sim_node::node`.

fn main() {
    msgs::bus::hangup_ends_the_run();
    if let Err(e) = sim_node::node::main_from_env() {
        eprintln!("Error: {e:#}");
        std::process::exit(sim_node::node::exit_code(&e));
    }
}
