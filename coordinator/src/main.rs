//! `coordinator serve` (the HTTP service), `coordinator local JOB.json` (the embedded
//! default), `coordinator figures RESULT.json`, `coordinator backup` and `coordinator
//! reanalyze`: a thin shell over the `coordinator`
//! library.

use clap::Parser;
use coordinator::config::{Cli, Command};

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let outcome = match cli.command {
        Command::Serve(args) => tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .map_err(anyhow::Error::from)
            .and_then(|rt| rt.block_on(coordinator::serve::run(*args))),
        Command::Local(args) => coordinator::local::run(args),
        Command::Figures(args) => coordinator::figures::command::run(args),
        Command::Backup(args) => coordinator::backup::run(args),
        Command::Reanalyze(args) => coordinator::reanalyze::run(args),
    };
    match outcome {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("coordinator: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
