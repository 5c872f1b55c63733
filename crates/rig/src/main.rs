//! `rig`: see `rig --help`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = rig::cli::Cli::parse();
    match rig::commands::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // `outer: inner: innermost`: no error repeats its source in its
            // own message, so each cause shows once.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
