//! The pull loop of a worker (issue 3).

/// Options of `worker --coordinator URL`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Base URL of the coordinator, e.g. http://10.0.0.5:8080.
    #[arg(long)]
    pub coordinator: Option<String>,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    anyhow::bail!(
        "the pull loop is not built yet (coordinator: {:?}); use `worker simulate` or `worker modes`",
        args.coordinator
    )
}
