//! `sim-node SCENE [--set k=v]... [--stride K] [--lossless]`: see `sim_node::node`.

fn main() {
    if let Err(e) = sim_node::node::main_from_env() {
        eprintln!("Error: {e:#}");
        std::process::exit(1);
    }
}
