//! The command line of `coordinator` and the logging set-up.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};

#[derive(Parser, Debug)]
#[command(
    name = "coordinator",
    version,
    about = "drillid coordinator: the Monte Carlo identification service"
)]
/// The command line of `coordinator`.
pub struct Cli {
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

/// What `coordinator` runs.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the HTTP service over an SQLite file.
    Serve(Box<ServeArgs>),
    /// Run one job on this machine: a coordinator on a loopback port, local worker
    /// processes, progress on stderr, the curve and δ_opt at the end.
    Local(LocalArgs),
    /// Write the figures of a saved result (`result.json`, as `GET /v1/jobs/{id}/result`
    /// gives it) as SVG files: the same files as `local` writes; with --png, PNG files
    /// of them beside. Also draws one run of `worker simulate --out` (its record's
    /// figures and, with lateral modes, the whirl, envelope and contact figures).
    Figures(FiguresArgs),
    /// Copy the database while the service runs (`VACUUM INTO`: one consistent instant,
    /// compacted) and check the copy with `PRAGMA integrity_check`. A coordinator started
    /// on the copy resumes its running jobs.
    Backup(BackupArgs),
    /// Analyse a done job's stored realizations again under another `analysis` block,
    /// with no simulation (docs/api.md, "Reanalysis"), on the database of a coordinator
    /// that is not running (e.g. `coordinator local --db PATH`'s); a running one takes
    /// `POST /v1/jobs/{id}/analyses`.
    Reanalyze(ReanalyzeArgs),
    /// Submit a job file to a running coordinator; prints the job's id.
    Submit(SubmitArgs),
    /// Where a job stands: state, progress, queue, per-δ counts, δ_opt once done.
    Status(JobArgs),
    /// Follow a job to its end with a progress display; the exit status says how it
    /// ended: 0 done, 3 failed, 4 cancelled, 5 --timeout reached (1: an error, 2: usage).
    Wait(WaitArgs),
    /// A done job's result: the whole JSON (docs/result.md) or the per-δ table (CSV).
    Result(ResultArgs),
    /// Cancel a job (its owner only).
    Cancel(JobArgs),
    /// Remove a finished job with its realizations (its owner only).
    Purge(PurgeArgs),
    /// The jobs, newest first, with filters.
    List(ListArgs),
    /// The user your token belongs to.
    Whoami(ConnectionArgs),
}

/// Where the coordinator is and who asks: the flags of every client command.
#[derive(Args, Debug, Clone)]
pub struct Connection {
    /// The coordinator's URL.
    #[arg(long, env = "DRILLID_URL", default_value = "http://127.0.0.1:8080")]
    pub url: String,
    /// A file holding your client token (one line; docs/api.md, "Tokens"): the token is
    /// in no command line or environment.
    #[arg(long, env = "DRILLID_TOKEN_FILE", value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// Your client token itself, from the environment only (a command line is visible
    /// to every user of the machine); not with --token-file.
    #[arg(skip = std::env::var("DRILLID_CLIENT_TOKEN").ok().map(Secret))]
    pub token: Option<Secret>,
    /// CA certificates (PEM) trusted besides the system's roots, for a coordinator
    /// serving HTTPS with a certificate of your own CA.
    #[arg(long, env = "DRILLID_CA_CERT", value_name = "PEM")]
    pub ca_cert: Option<PathBuf>,
}

/// The flags of a client command with no other argument (`whoami`).
#[derive(Args, Debug, Clone)]
pub struct ConnectionArgs {
    /// The coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The flags of `coordinator submit`.
#[derive(Args, Debug, Clone)]
pub struct SubmitArgs {
    /// The job spec (JSON, docs/api.md, "The job spec"); `-` reads it from stdin. A
    /// record's `path` is read relative to the file's directory and sent as its content.
    pub job: PathBuf,
    /// Store nothing: print what the job would do (the resolved spec, realizations
    /// planned per δ, the CPU time estimated from a step timed on the coordinator, the
    /// memory bound of its analysis) as JSON (`POST /v1/jobs?dry_run=true`).
    #[arg(long)]
    pub dry_run: bool,
    /// The coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The flags of a client command on one job (`status`, `cancel`).
#[derive(Args, Debug, Clone)]
pub struct JobArgs {
    /// The job's id (as `submit` printed it).
    pub id: String,
    /// Print the coordinator's JSON as it is, instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// The coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The flags of `coordinator wait`.
#[derive(Args, Debug, Clone)]
pub struct WaitArgs {
    /// The job's id.
    pub id: String,
    /// Seconds between two looks at the job.
    #[arg(long, default_value_t = 2.0)]
    pub interval: f64,
    /// Give up after this many seconds (exit 5); none by default.
    #[arg(long)]
    pub timeout: Option<f64>,
    /// The coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The forms of `coordinator result`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ResultFormat {
    /// The whole result (`GET /v1/jobs/{id}/result`, docs/result.md).
    Json,
    /// One line per grid δ (`GET /v1/jobs/{id}/result.csv`, docs/result.md, "As a table").
    Csv,
}

/// The flags of `coordinator result`.
#[derive(Args, Debug, Clone)]
pub struct ResultArgs {
    /// The job's id.
    pub id: String,
    /// The whole JSON, or the per-δ table.
    #[arg(long, value_enum, default_value_t = ResultFormat::Json)]
    pub format: ResultFormat,
    /// Write it to this file instead of stdout.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// The coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The flags of `coordinator purge`.
#[derive(Args, Debug, Clone)]
pub struct PurgeArgs {
    /// The job's id (done, failed or cancelled).
    pub id: String,
    /// Keep its result and figures; remove only the realizations and batches.
    #[arg(long)]
    pub keep_results: bool,
    /// The coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The order of `coordinator list`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ListOrder {
    /// The newest job first.
    Newest,
    /// The oldest job first.
    Oldest,
}

/// The flags of `coordinator list`.
#[derive(Args, Debug, Clone)]
pub struct ListArgs {
    /// Only this user's jobs (`--mine`: yours).
    #[arg(long, conflicts_with = "mine")]
    pub owner: Option<String>,
    /// Only your own jobs.
    #[arg(long)]
    pub mine: bool,
    /// Only the jobs in this state (queued, running, analyzing, done, failed, cancelled).
    #[arg(long)]
    pub state: Option<String>,
    /// Only the jobs whose name contains this text.
    #[arg(long)]
    pub name: Option<String>,
    /// Which end of the list comes first.
    #[arg(long, value_enum, default_value_t = ListOrder::Newest)]
    pub order: ListOrder,
    /// At most this many jobs (1 to 1000).
    #[arg(long, default_value_t = 20)]
    pub limit: u32,
    /// Print the coordinator's JSON as it is, instead of a table.
    #[arg(long)]
    pub json: bool,
    /// The coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The form of the log lines (`serve --log-format`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines, coloured only on a terminal.
    Text,
    /// One JSON object a line, for a log collector.
    Json,
}

/// The flags of `coordinator serve`, made into [`Settings`] by [`crate::serve::settings`].
#[derive(Args, Debug, Clone)]
pub struct ServeArgs {
    /// SQLite database file, created and migrated on start.
    #[arg(long, default_value = "drillid.sqlite")]
    pub db: PathBuf,
    /// Address to listen on; port 0 picks a free port (the log says which).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Serve HTTPS with this certificate chain (PEM, the server's certificate first);
    /// with --tls-key (docs/api.md, "Transport").
    #[arg(long, value_name = "PEM", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM: PKCS#8, PKCS#1 or SEC1).
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Serve plain HTTP on a non-loopback --listen: only behind a proxy that terminates
    /// TLS in front of the coordinator (the log warns).
    #[arg(long, conflicts_with = "tls_cert")]
    pub allow_plaintext: bool,
    /// Bearer token of the client API (/v1/jobs…, /v1/workers). Prefer the environment
    /// variable: a command line is visible to every user of the machine.
    #[arg(long, env = "DRILLID_CLIENT_TOKEN", hide_env_values = true)]
    pub client_token: Option<Secret>,
    /// Client users, one `NAME TOKEN` a line (blank lines and `#` comments allowed;
    /// docs/api.md, "Tokens"); the jobs a user submits are its own to cancel. Beside it,
    /// --client-token is the user `default`.
    #[arg(long, value_name = "FILE")]
    pub client_tokens: Option<PathBuf>,
    /// Bearer token of the worker protocol (/v1/work…). Without both tokens the
    /// coordinator refuses to listen on an address other than loopback.
    #[arg(long, env = "DRILLID_WORKER_TOKEN", hide_env_values = true)]
    pub worker_token: Option<Secret>,
    /// The worker token read from this file (trimmed, one token), so that it is in no
    /// environment or command line; not with --worker-token.
    #[arg(long, value_name = "FILE")]
    pub worker_token_file: Option<PathBuf>,
    /// Seconds a claimed batch stays leased without a heartbeat.
    #[arg(long, default_value_t = 60.0)]
    pub lease_seconds: f64,
    /// Batches per δ enqueued beyond what the convergence rule needs now (keeps many
    /// workers busy on a small grid, at the cost of some realizations never used).
    #[arg(long, default_value_t = 0)]
    pub lookahead_batches: usize,
    /// Largest request body, MiB (a job with a long measured series is large).
    #[arg(long, default_value_t = 256)]
    pub max_body_mib: usize,
    /// Longest time to answer one request, the upload of its body included (408 after).
    #[arg(long, default_value_t = 120.0)]
    pub request_timeout_seconds: f64,
    /// The form of the log lines on stderr: text, or one JSON object a line.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// Seconds after its last request during which a worker counts as active in
    /// `/metrics` (`drillid_workers_active`): the workers' own `--death-timeout`.
    #[arg(long, default_value_t = 60.0)]
    pub worker_death_timeout_seconds: f64,
    /// Refuse at submit a job whose analysis may take more memory than this, MiB (the
    /// estimate of docs/deploy.md, "Memory of the coordinator", for the job at its
    /// largest). Set it below the memory the coordinator may use (a container's limit):
    /// a job analysed beyond it would be killed, and analysed again at each restart.
    #[arg(long, value_name = "MIB", value_parser = clap::value_parser!(u64).range(1..))]
    pub max_analysis_memory_mib: Option<u64>,
    /// The largest fraction of the last minute's claimed realizations one owner gets
    /// while an owner under it has work waiting (docs/api.md, "Fair shares"); 1 leaves
    /// the shares to the priorities alone.
    #[arg(long, value_name = "FRACTION", default_value_t = 1.0, value_parser = share_fraction)]
    pub max_share_per_owner: f64,
    /// Admit workers with this numerics fingerprint besides the coordinator's own
    /// (docs/api.md, "Numerics"): their realizations may differ from this build's in the
    /// last bits, and every result records the fingerprints that contributed to it.
    #[arg(long, value_name = "HEX", value_parser = fingerprint)]
    pub accept_numerics: Option<String>,
    /// Purge the jobs finished (done, failed, cancelled) more than this many days ago,
    /// in the upkeep loop, each purge logged (docs/deploy.md, "The database"). A
    /// fraction of a day is allowed.
    #[arg(long, value_name = "DAYS", value_parser = retain_days)]
    pub retain_days: Option<f64>,
    /// With `--retain-days`: keep each purged job's result (status, result, figures),
    /// drop only its realizations and batches.
    #[arg(long, requires = "retain_days")]
    pub keep_results: bool,
    /// Let the database file grow to at most this size, e.g. `200GiB` (bytes, or with a
    /// suffix KiB, MiB, GiB, TiB, KB, MB, GB, TB). Beyond it uploads are answered 503
    /// as on a full disk, until a purge frees pages (docs/deploy.md, "The database").
    /// Default: as far as the disk allows.
    #[arg(long, value_name = "SIZE", value_parser = byte_size)]
    pub max_database_size: Option<u64>,
    /// A name clients and workers reach the coordinator by (repeatable, or
    /// comma-separated in the variable; `*.domain` for every name under it). A request
    /// whose `Host` is none of these, of the certificate's names, of `localhost` on
    /// loopback or an IP address is refused with 421 (docs/api.md, "Browsers").
    #[arg(
        long = "allowed-host",
        value_name = "NAME",
        env = "DRILLID_ALLOWED_HOSTS",
        value_delimiter = ','
    )]
    pub allowed_hosts: Vec<String>,
    /// With HTTPS: the `max-age` of `Strict-Transport-Security`, seconds (0 tells
    /// browsers to forget it).
    #[arg(long, value_name = "SECONDS", default_value_t = 31_536_000)]
    pub hsts_max_age_seconds: u64,
    /// Failed authentications one address may make at once before it is answered 429
    /// (docs/api.md, "Tokens").
    #[arg(long, value_name = "N", default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..))]
    pub auth_failure_burst: u32,
    /// Failed authentications per minute one address may go on making after its burst.
    #[arg(long, value_name = "N", default_value_t = 60, value_parser = clap::value_parser!(u32).range(1..))]
    pub auth_failures_per_minute: u32,
    /// Test hook: wait this long before each analysis, so that a test can watch a job
    /// in the `analyzing` state.
    #[arg(long, default_value_t = 0, hide = true)]
    pub analysis_delay_ms: u64,
}

/// `--retain-days`: a finite number of days ≥ 0.
fn retain_days(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!(
            "expected a number of days >= 0 (e.g. 90 or 0.5), got '{text}'"
        )),
    }
}

/// `--max-database-size`: bytes, or a number with a binary (KiB…) or decimal (KB…)
/// suffix; at least 1 MiB (a database smaller than that could not hold one job).
fn byte_size(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let scale: u64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "kib" => 1 << 10,
        "mib" => 1 << 20,
        "gib" => 1 << 30,
        "tib" => 1 << 40,
        "kb" => 1_000,
        "mb" => 1_000_000,
        "gb" => 1_000_000_000,
        "tb" => 1_000_000_000_000,
        _ => {
            return Err(format!(
                "unknown unit in '{text}': use bytes or KiB, MiB, GiB, TiB (KB, MB, GB, TB)"
            ));
        }
    };
    let bytes = match number.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => v * scale as f64,
        _ => return Err(format!("expected a size such as 200GiB, got '{text}'")),
    };
    if bytes < (1u64 << 20) as f64 {
        return Err(format!("'{text}' is below the smallest size, 1MiB"));
    }
    Ok(bytes.min(u64::MAX as f64) as u64)
}

/// The arguments of `coordinator local`.
#[derive(Args, Debug, Clone)]
pub struct LocalArgs {
    /// The job spec (JSON, as for POST /v1/jobs).
    pub job: PathBuf,
    /// Worker processes to start.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Realizations each worker runs at once (default: the cores divided among the workers).
    #[arg(long)]
    pub threads: Option<usize>,
    /// SQLite file (default: a temporary file, removed at the end).
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Directory for result.json, the figures and the logs.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// The worker binary (default: `worker` next to this executable).
    #[arg(long, env = "DRILLID_WORKER_BIN")]
    pub worker_bin: Option<PathBuf>,
    /// Seconds a claimed batch stays leased without a heartbeat.
    #[arg(long, default_value_t = 30.0)]
    pub lease_seconds: f64,
}

/// The arguments of `coordinator reanalyze`.
#[derive(Args, Debug, Clone)]
pub struct ReanalyzeArgs {
    /// The request (JSON, as for POST /v1/jobs/{id}/analyses): `{"analysis": {…}}`, a
    /// merge patch of the job's analysis block, e.g. `{"analysis": {"likelihood":
    /// "common_basis"}}`.
    pub analysis: PathBuf,
    /// The coordinator's database (`local --db`, `serve --db`).
    #[arg(long)]
    pub db: PathBuf,
    /// The job (default: the last done job of the database).
    #[arg(long)]
    pub job: Option<String>,
    /// Directory for result.json, the figures and the log.
    #[arg(long, default_value = "out-reanalysis")]
    pub out: PathBuf,
}

/// The arguments of `coordinator figures`.
#[derive(Args, Debug, Clone)]
pub struct FiguresArgs {
    /// The result (JSON, docs/result.md), or a run of `worker simulate --out`; or, when
    /// no such file exists, the id of a done job, whose figures are fetched from the
    /// coordinator of --url.
    pub result: PathBuf,
    /// Directory for the SVG files (and the PNG files of --png), created if needed
    /// (default: the result's directory; for a job, `figures-ID`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write each figure as NAME.png beside its NAME.svg (the SVGs are written as
    /// without it), for a report: rasterized from that SVG with the font embedded in
    /// this binary (DejaVu Sans 2.37), never the system's, so the same SVG gives the same
    /// PNG bytes wherever this build runs (docs/api.md, "Figures as PNG").
    #[arg(long)]
    pub png: bool,
    /// With --png: pixels per SVG unit, more than 0 and at most 8. A chart (760 × 440
    /// units) is 1520 × 880 px at the default 2, the calibration (760 × 600) 1520 × 1200
    /// px; each side is round(units × S).
    #[arg(long, value_name = "S", default_value_t = crate::figures::png::DEFAULT_SCALE,
          requires = "png", value_parser = crate::figures::png::parse_scale)]
    pub png_scale: f32,
    /// With a job's id: the coordinator and your token.
    #[command(flatten)]
    pub connection: Connection,
}

/// The flags of `coordinator backup`.
#[derive(Args, Debug, Clone)]
pub struct BackupArgs {
    /// The coordinator's database (its `--db`).
    #[arg(long)]
    pub db: PathBuf,
    /// The copy to write; it must not exist.
    #[arg(long, required_unless_present = "into", conflicts_with = "into")]
    pub to: Option<PathBuf>,
    /// Write the copy into this directory (made if missing) as
    /// `drillid-YYYYMMDDTHHMMSS.sssZ.sqlite`, the time of the backup in UTC: what a
    /// timer or a CronJob runs.
    #[arg(long, value_name = "DIR")]
    pub into: Option<PathBuf>,
    /// With `--into`: once the new copy has passed its check, remove the oldest
    /// `drillid-*.sqlite` of DIR beyond the newest N.
    #[arg(long, value_name = "N", requires = "into", value_parser = clap::value_parser!(u64).range(1..))]
    pub keep: Option<u64>,
}

/// What the service is run with. Its `Debug` form hides the tokens.
#[derive(Clone)]
pub struct Settings {
    /// The names the coordinator answers to (`--allowed-host`, the certificate's).
    pub allowed_hosts: crate::http::hosts::AllowedHosts,
    /// The `max-age` of `Strict-Transport-Security`, set when serving HTTPS only.
    pub hsts_max_age: Option<Duration>,
    /// The failed authentications an address may make at once, and how often one more
    /// is allowed after them.
    pub auth_failures: crate::http::failure_limit::FailureBudget,
    /// The checks that keep a page of another site out: JSON bodies only, writes from
    /// the coordinator's own origin only, the `Host` one of its names (docs/api.md,
    /// "Browsers"). Always on but in the hostile-browser test's control, which switches
    /// them off to show that its attacks would otherwise succeed.
    pub cross_site_checks: bool,
    /// How long a claimed batch stays leased without a heartbeat.
    pub lease: Duration,
    /// Batches enqueued per δ beyond what the convergence rule needs now.
    pub lookahead_batches: usize,
    /// Bearer token of the client API (`/v1/jobs…`, `/v1/workers`) of the user
    /// `default`; with no [`Settings::client_tokens`] either, the client API is open.
    pub client_token: Option<String>,
    /// The named client users (`--client-tokens FILE`), names and tokens all distinct.
    pub client_tokens: Vec<crate::access::ClientToken>,
    /// Bearer token of the worker protocol (`/v1/work…`); None: open.
    pub worker_token: Option<String>,
    /// Largest accepted request body (413 above).
    pub max_body_bytes: usize,
    /// Longest time to answer one request, body upload included (408 after).
    pub request_timeout: Duration,
    /// Pause before each analysis (a test hook; zero in production).
    pub analysis_delay: Duration,
    /// How long after its last request a worker counts as active (the workers'
    /// `--death-timeout`, 60 s by default).
    pub worker_death_timeout: Duration,
    /// The most memory the analysis of one job may take (bytes, by the model of
    /// docs/deploy.md, "Memory of the coordinator"); a larger job is refused at submit.
    /// None: no bound.
    pub max_analysis_memory: Option<u64>,
    /// The largest share of the last minute's claims one owner gets while another
    /// owner has work waiting (`--max-share-per-owner`), in (0, 1].
    pub max_share_per_owner: f64,
    /// A numerics fingerprint admitted besides the coordinator's own
    /// (`--accept-numerics`).
    pub accept_numerics: Option<String>,
    /// Purge finished jobs older than this (`--retain-days`); None: keep every job.
    pub retention: Option<Duration>,
    /// Retention keeps the results (`--keep-results`).
    pub keep_results: bool,
}

impl std::fmt::Debug for Settings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use crate::access::hidden;
        f.debug_struct("Settings")
            .field("lease", &self.lease)
            .field("lookahead_batches", &self.lookahead_batches)
            .field("client_token", &hidden(&self.client_token))
            .field("client_tokens", &self.client_tokens)
            .field("worker_token", &hidden(&self.worker_token))
            .field("max_body_bytes", &self.max_body_bytes)
            .field("request_timeout", &self.request_timeout)
            .field("analysis_delay", &self.analysis_delay)
            .field("worker_death_timeout", &self.worker_death_timeout)
            .field("max_analysis_memory", &self.max_analysis_memory)
            .field("max_share_per_owner", &self.max_share_per_owner)
            .field("accept_numerics", &self.accept_numerics)
            .field("allowed_hosts", &self.allowed_hosts)
            .field("hsts_max_age", &self.hsts_max_age)
            .field("auth_failures", &self.auth_failures)
            .field("cross_site_checks", &self.cross_site_checks)
            .finish()
    }
}

impl Settings {
    /// The tokens the service starts with (a reload replaces them: [`crate::state`]).
    pub fn credentials(&self) -> crate::access::Credentials {
        crate::access::Credentials {
            client_token: self.client_token.clone(),
            client_tokens: self.client_tokens.clone(),
            worker_token: self.worker_token.clone(),
        }
    }
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            lease: Duration::from_secs(60),
            lookahead_batches: 0,
            client_token: None,
            client_tokens: Vec::new(),
            worker_token: None,
            max_body_bytes: 256 << 20,
            request_timeout: Duration::from_secs(120),
            analysis_delay: Duration::ZERO,
            worker_death_timeout: Duration::from_secs(60),
            max_analysis_memory: None,
            max_share_per_owner: 1.0,
            accept_numerics: None,
            retention: None,
            keep_results: false,
            allowed_hosts: Default::default(),
            hsts_max_age: None,
            auth_failures: Default::default(),
            cross_site_checks: true,
        }
    }
}

/// `--accept-numerics`: a fingerprint as `worker --print-numerics` prints it.
fn fingerprint(text: &str) -> Result<String, String> {
    let text = text.trim();
    if shared::numerics::is_fingerprint(text) {
        Ok(text.to_string())
    } else {
        Err(format!(
            "expected a numerics fingerprint ({} lowercase hex digits, as `worker --print-numerics` \
             prints it), got '{text}'",
            shared::numerics::FINGERPRINT_LEN
        ))
    }
}

/// `--max-share-per-owner`: a fraction in (0, 1].
fn share_fraction(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(f) if f > 0.0 && f <= 1.0 => Ok(f),
        _ => Err(format!("expected a fraction in (0, 1], got '{text}'")),
    }
}

/// A token from the command line or the environment, hidden from `Debug` (one type for
/// both binaries, in `shared`: the worker's `--token` is one too).
pub use shared::secret::Secret;

/// A token given as an empty string counts as none.
pub fn token(t: &Option<Secret>) -> Option<String> {
    t.as_ref()
        .map(|s| s.0.trim().to_string())
        .filter(|s| !s.is_empty())
}

/// A timing flag's value, checked by [`shared::protocol::checked_seconds`] (a huge value
/// is an error naming the flag, not a panic).
pub fn seconds(s: f64, what: &str) -> anyhow::Result<Duration> {
    shared::protocol::checked_seconds(s).map_err(|e| anyhow::anyhow!("{what}: {e}"))
}

/// Structured logs on stderr (or into `file`), `RUST_LOG` filtering (default info).
pub fn init_logging(format: LogFormat, file: Option<std::fs::File>) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt().with_env_filter(filter);
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let result = match (format, file) {
        (LogFormat::Json, Some(f)) => builder
            .json()
            .with_writer(std::sync::Mutex::new(f))
            .try_init(),
        (LogFormat::Text, Some(f)) => builder
            .with_ansi(false)
            .with_writer(std::sync::Mutex::new(f))
            .try_init(),
        (LogFormat::Json, None) => builder.json().with_writer(std::io::stderr).try_init(),
        (LogFormat::Text, None) => builder
            .with_ansi(ansi)
            .with_writer(std::io::stderr)
            .try_init(),
    };
    // Already initialised (a test, or `local` inside another program): keep that one.
    let _ = result;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_hidden_from_debug_and_help() {
        let cli = Cli::try_parse_from([
            "coordinator",
            "serve",
            "--client-token",
            "c-7f3a-secret",
            "--worker-token",
            "w-91bd-secret",
        ])
        .unwrap();
        let shown = format!("{cli:?}");
        assert!(shown.contains("Secret(<hidden>)"), "{shown}");
        assert!(!shown.contains("c-7f3a-secret") && !shown.contains("w-91bd-secret"));
        let Command::Serve(args) = cli.command else {
            panic!("not serve")
        };
        assert_eq!(token(&args.client_token).as_deref(), Some("c-7f3a-secret"));
        assert_eq!(token(&Some(Secret("  ".into()))), None);
    }

    #[test]
    fn database_sizes_read_with_their_units() {
        assert_eq!(byte_size("1048576"), Ok(1 << 20));
        assert_eq!(byte_size("200GiB"), Ok(200 << 30));
        assert_eq!(byte_size(" 1.5 MiB "), Ok(3 << 19));
        assert_eq!(byte_size("2gb"), Ok(2_000_000_000));
        assert_eq!(byte_size("3TB"), Ok(3_000_000_000_000));
        for bad in ["", "GiB", "12 parsecs", "-1GiB", "1e3MiB", "1000", "1KiB"] {
            let e = byte_size(bad).unwrap_err();
            assert!(e.contains(bad.trim()), "{bad}: {e}");
        }
    }

    /// A huge or non-finite duration is an error naming its flag, never a panic.
    #[test]
    fn huge_durations_are_errors_naming_the_flag() {
        for bad in [1e300, f64::INFINITY, f64::NAN, 0.0, -5.0] {
            let err = seconds(bad, "--lease-seconds").unwrap_err().to_string();
            assert!(err.starts_with("--lease-seconds: expected"), "{bad}: {err}");
        }
        assert_eq!(seconds(90.0, "--lease-seconds").unwrap().as_secs(), 90);
    }
}
