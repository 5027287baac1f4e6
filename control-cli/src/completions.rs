//! `control-cli completions SHELL`: a completion script for bash, zsh, fish, elvish or
//! PowerShell on stdout, e.g. `control-cli completions bash > /etc/bash_completion.d/control-cli`
//! or `source <(control-cli completions bash)`.

use clap::Args;
use clap_complete::Shell;

#[derive(Debug, Clone, Args)]
pub struct CompletionsArgs {
    /// bash, zsh, fish, elvish or powershell.
    pub shell: Shell,
}

/// Writes the script for `command` (the whole CLI) to stdout.
pub fn run(args: CompletionsArgs, mut command: clap::Command) -> anyhow::Result<()> {
    let name = command.get_name().to_string();
    clap_complete::generate(args.shell, &mut command, name, &mut std::io::stdout());
    Ok(())
}
