//! `worker`: pulls realization batches from a coordinator and simulates them
//! (`worker --coordinator URL`), or runs one realization or the modal analysis on this
//! machine without a coordinator (`worker simulate`, `worker modes`, `worker params`). A thin shell over
//! [`worker::cli`] and [`worker::runner`].

use clap::Parser;
use worker::cli::{Cli, Command};

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let outcome = match cli.command {
        Some(Command::Simulate(args)) => worker::cli::simulate(&args),
        Some(Command::Modes(args)) => worker::cli::modes(&args),
        Some(Command::Params(args)) => worker::cli::params(&args),
        None => worker::runner::run(cli.run),
    };
    match outcome {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("worker: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
