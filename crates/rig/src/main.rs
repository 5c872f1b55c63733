//! `rig`: see `rig --help`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = rig::cli::Cli::parse();
    let run = rig::commands::Request::try_from(cli)
        .map_err(anyhow::Error::from)
        .and_then(rig::commands::run);
    match run {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // `outer: inner: innermost`: no error repeats its source in its
            // own message, so each cause shows once.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
