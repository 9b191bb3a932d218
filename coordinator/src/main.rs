//! `coordinator serve` (the HTTP service), `coordinator local JOB.json` (the embedded
//! default), `coordinator figures RESULT.json`, `coordinator backup`, `coordinator
//! reanalyze`, and the client commands (`submit`, `status`, `wait`, `result`, `cancel`,
//! `purge`, `list`, `whoami`): a thin shell over the `coordinator` library.

use std::process::ExitCode;

use clap::Parser;
use coordinator::client::commands;
use coordinator::config::{Cli, Command};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let done = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    let outcome = match cli.command {
        Command::Serve(args) => done(
            tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
                .map_err(anyhow::Error::from)
                .and_then(|rt| rt.block_on(coordinator::serve::run(*args))),
        ),
        Command::Local(args) => done(coordinator::local::run(args)),
        Command::Figures(args) => coordinator::figures::command::run(args),
        Command::Backup(args) => done(coordinator::backup::run(args)),
        Command::Reanalyze(args) => done(coordinator::reanalyze::run(args)),
        Command::Submit(args) => commands::submit(args),
        Command::Status(args) => commands::status(args),
        Command::Wait(args) => commands::wait(args),
        Command::Result(args) => commands::result(args),
        Command::Cancel(args) => commands::cancel(args),
        Command::Purge(args) => commands::purge(args),
        Command::List(args) => commands::list(args),
        Command::Whoami(args) => commands::whoami(args),
    };
    match outcome {
        Ok(code) => code,
        Err(e) => {
            eprintln!("coordinator: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
