//! The repository's Slurm job array (`deploy/slurm/worker-array.sbatch`, docs/deploy.md
//! "Slurm") on a real one-node Slurm cluster: Debian's munged, slurmctld and slurmd,
//! started by this test on a configuration of its own in a temporary directory, and a
//! real coordinator on loopback whose worker token is a file (docs/deploy.md, "Tokens
//! and certificates"). Two array tasks of one CPU each finish a job whose result is the
//! library's `identify()` byte for byte; a second job's array is `scancel`led halfway:
//! its workers drain on the SIGTERM and exit 0, no batch stays leased, and a new array
//! finishes the job with the same bytes. The token is in no environment and on no
//! command line of the workers slurmd started, in no output file and nowhere in Slurm's
//! state.
//!
//! Needs root (slurmd runs jobs as their user and munged as `munge`) and the packages
//! `slurmctld slurmd slurm-client munge`; without them the test says so and skips
//! (fails with `CI=true`).

use std::cell::RefCell;
use std::ffi::OsStr;
use std::io::Read;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use drillid_tests::{
    Coordinator, FakeWorker, Http, TempDir, assert_prefixes_stored_once, query, required_tool,
    sigterm, wait_exit, wait_for,
};
use serde_json::Value;

use crate::service::{assert_result_is_reference, bins};

/// Ten δ of the axial–torsional preset at Δt = 1e-3 over 120 s, 80 to 160 realizations
/// each (about 950 in all): 10–20 s for two one-thread workers, long enough to cancel the
/// array halfway through the second job.
const SPEC: &str = r#"{
  "name": "slurm",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 120}},
  "deltas": [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.10],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 11, "batch_size": 10, "min_realizations": 80, "max_realizations": 160,
               "window": 2, "tol": 0.02},
  "analysis": {"t_window": [70.0, 120.0], "n_t": 5000}
}"#;

/// The second job: [`SPEC`] with other germs, so that it reuses only the deterministic
/// run and the experiment of the first (docs/api.md, "Reuse across jobs") and its
/// workers have realizations to simulate when the array is cancelled.
static SPEC2: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    let other = SPEC.replacen(r#""seed": 11"#, r#""seed": 12"#, 1);
    assert_ne!(other, SPEC, "SPEC names its sampling seed");
    other
});

/// The longest wait for one job (the machine may be shared with other tests).
const JOB_TIMEOUT: Duration = Duration::from_secs(240);

/// The Slurm and munge programs the test runs.
struct Tools {
    munged: PathBuf,
    setpriv: PathBuf,
    slurmctld: PathBuf,
    slurmd: PathBuf,
    sbatch: PathBuf,
    squeue: PathBuf,
    scancel: PathBuf,
    scontrol: PathBuf,
    sinfo: PathBuf,
}

impl Tools {
    /// Every tool, or None (the test skips; with `CI=true` it has already panicked).
    fn find() -> Option<Tools> {
        let apt = "apt-get install slurmctld slurmd slurm-client munge";
        let tool = |name: &str, hint: &str| required_tool(name, hint);
        Some(Tools {
            munged: tool("munged", apt)?,
            setpriv: tool("setpriv", "apt-get install util-linux")?,
            slurmctld: tool("slurmctld", apt)?,
            slurmd: tool("slurmd", apt)?,
            sbatch: tool("sbatch", apt)?,
            squeue: tool("squeue", apt)?,
            scancel: tool("scancel", apt)?,
            scontrol: tool("scontrol", apt)?,
            sinfo: tool("sinfo", apt)?,
        })
    }
}

/// Whether this process runs as root; if not, says that the test skips (fails with
/// `CI=true`): slurmd must run as root to start jobs, and munged as the `munge` user.
fn running_as_root() -> bool {
    let uid = Command::new("id")
        .arg("-u")
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if uid.as_deref() == Some("0") {
        return true;
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "CI=true and not root (uid {uid:?}): slurmd and munged need root"
    );
    eprintln!("skipped: not root (uid {uid:?}); slurmd and munged need root");
    false
}

/// The output of `cmd`, panicking if it cannot start.
fn run(cmd: &mut Command) -> Output {
    cmd.output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"))
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Two ports free on loopback now (Slurm binds them a moment later; the window is short).
fn free_ports() -> (u16, u16) {
    let a = TcpListener::bind("127.0.0.1:0").expect("a free port");
    let b = TcpListener::bind("127.0.0.1:0").expect("a free port");
    (
        a.local_addr().unwrap().port(),
        b.local_addr().unwrap().port(),
    )
}

/// `id -u NAME` / `id -g NAME`.
fn id_of(flag: &str, user: &str) -> u32 {
    let out = run(Command::new("id").args([flag, user]));
    assert!(
        out.status.success(),
        "no user {user}: `id {flag} {user}` failed"
    );
    stdout(&out)
        .trim()
        .parse()
        .unwrap_or_else(|e| panic!("id {flag} {user}: {e}"))
}

fn set_mode(path: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .unwrap_or_else(|e| panic!("chmod {mode:o} {}: {e}", path.display()));
}

/// The short host name: slurmctld serves only if `SlurmctldHost` names this host.
fn short_hostname() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").expect("the host name");
    name.trim()
        .split('.')
        .next()
        .unwrap_or("localhost")
        .to_string()
}

/// CPUs and memory (MiB) of this machine, for the node's line of slurm.conf: slurmd
/// drains a node that claims more than it has.
fn cpus_and_memory() -> (usize, u64) {
    let cpus = Command::new("nproc")
        .output()
        .ok()
        .and_then(|o| stdout(&o).trim().parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let meminfo = std::fs::read_to_string("/proc/meminfo").expect("/proc/meminfo");
    let kib: u64 = meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemTotal:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("MemTotal in /proc/meminfo");
    (cpus, kib / 1024)
}

/// One task of an array, as `scontrol show job` reports it.
#[derive(Debug, Clone, PartialEq)]
struct ArrayTask {
    task: u32,
    state: String,
    exit_code: String,
}

/// A one-node Slurm cluster of this test's own: munged on its own socket, slurmctld
/// and slurmd in the foreground as children of this process, everything in a
/// temporary directory. Dropped (also when the test fails): cancels every array it
/// submitted, stops the three daemons by pid, kills by pid any process still carrying
/// this cluster's `SLURM_CONF` (a job step slurmd left behind), then removes its
/// directory — and nothing else.
struct Slurm {
    tools: Tools,
    conf: PathBuf,
    /// Started daemons, in start order (stopped in reverse).
    daemons: Vec<(&'static str, Child)>,
    /// Arrays submitted with [`Slurm::sbatch`].
    arrays: RefCell<Vec<String>>,
    /// Last field: removed after `drop` has stopped the daemons.
    dir: TempDir,
}

impl Slurm {
    fn start(tools: Tools) -> Slurm {
        let dir = TempDir::new("slurm-cluster");
        let root = dir.path().to_path_buf();
        // munged refuses a socket directory others cannot enter, and a key others may
        // read; both belong to `munge`, as munged runs as that user.
        set_mode(&root, 0o755);
        let munge = root.join("munge");
        std::fs::create_dir(&munge).expect("the munge directory");
        let key = munge.join("munge.key");
        let mut bytes = vec![0u8; 1024];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .expect("1024 random bytes");
        std::fs::write(&key, &bytes).expect("the munge key");
        set_mode(&key, 0o400);
        set_mode(&munge, 0o755);
        let (uid, gid) = (id_of("-u", "munge"), id_of("-g", "munge"));
        for path in [&munge, &key] {
            std::os::unix::fs::chown(path, Some(uid), Some(gid))
                .unwrap_or_else(|e| panic!("chown munge {}: {e}", path.display()));
        }
        let socket = munge.join("munge.socket");
        let conf = root.join("slurm.conf");
        let mut slurm = Slurm {
            tools,
            conf: conf.clone(),
            daemons: Vec::new(),
            arrays: RefCell::new(Vec::new()),
            dir,
        };

        // setpriv execs munged (no fork), so the child's pid is the daemon's.
        let munged = slurm.spawn(
            "munged",
            Command::new(&slurm.tools.setpriv)
                .args(["--reuid=munge", "--regid=munge", "--init-groups", "--"])
                .arg(&slurm.tools.munged)
                .arg("--foreground")
                .arg(format!("--socket={}", socket.display()))
                .arg(format!("--key-file={}", key.display()))
                .arg(format!("--pid-file={}", munge.join("munged.pid").display()))
                .arg(format!(
                    "--seed-file={}",
                    munge.join("munged.seed").display()
                )),
        );
        slurm.daemons.push(("munged", munged));
        wait_for(Duration::from_secs(20), Duration::from_millis(50), || {
            socket.exists().then_some(())
        })
        .unwrap_or_else(|| panic!("munged made no socket:\n{}", slurm.logs()));

        for sub in ["state", "spool"] {
            std::fs::create_dir(root.join(sub)).expect("a Slurm directory");
        }
        let (ctld_port, slurmd_port) = free_ports();
        let (cpus, memory_mib) = cpus_and_memory();
        let host = short_hostname();
        let r = root.display();
        // The smallest configuration that runs jobs without cgroups or a database
        // (slurm.conf(5)): processes tracked by their parent, no task binding, root as
        // Slurm's user; CPUs as the consumable (CR_CPU), so that two one-CPU tasks run
        // at once on two cores. Finished jobs stay visible to `scontrol` for 10 min
        // (MinJobAge), since there is no accounting (`sacct`) to ask afterwards; a
        // cancelled job gets SIGKILL 30 s after SIGTERM (KillWait), ample for a drain.
        let text = format!(
            "ClusterName=drillidtest\n\
             SlurmctldHost={host}(127.0.0.1)\n\
             SlurmctldPort={ctld_port}\n\
             SlurmdPort={slurmd_port}\n\
             SlurmUser=root\n\
             SlurmdUser=root\n\
             AuthType=auth/munge\n\
             CredType=cred/munge\n\
             AuthInfo=socket={socket}\n\
             StateSaveLocation={r}/state\n\
             SlurmdSpoolDir={r}/spool\n\
             SlurmctldPidFile={r}/slurmctld.pid\n\
             SlurmdPidFile={r}/slurmd.pid\n\
             SlurmctldLogFile={r}/slurmctld.log\n\
             SlurmdLogFile={r}/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_CPU\n\
             MpiDefault=none\n\
             MailProg=/bin/true\n\
             JobAcctGatherType=jobacct_gather/none\n\
             AccountingStorageType=accounting_storage/none\n\
             ReturnToService=2\n\
             MinJobAge=600\n\
             KillWait=30\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={} State=UNKNOWN\n\
             PartitionName=drillid Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
            memory_mib / 2,
            socket = socket.display(),
        );
        std::fs::write(&conf, text).expect("slurm.conf");

        let ctld = slurm.spawn(
            "slurmctld",
            Command::new(&slurm.tools.slurmctld)
                .arg("-D")
                .arg("-f")
                .arg(&conf),
        );
        slurm.daemons.push(("slurmctld", ctld));
        let slurmd = slurm.spawn(
            "slurmd",
            Command::new(&slurm.tools.slurmd)
                .args(["-D", "-N", &host])
                .arg("-f")
                .arg(&conf),
        );
        slurm.daemons.push(("slurmd", slurmd));

        // The node takes jobs once slurmd has registered with slurmctld.
        wait_for(Duration::from_secs(120), Duration::from_millis(250), || {
            let out = slurm
                .command(&slurm.tools.sinfo)
                .args(["-h", "-N", "-o", "%N %T"])
                .output()
                .ok()?;
            (stdout(&out).trim() == format!("{host} idle")).then_some(())
        })
        .unwrap_or_else(|| panic!("the node is not idle after 120 s:\n{}", slurm.logs()));
        slurm
    }

    /// A daemon of this cluster, its stdout and stderr in `NAME.out`.
    fn spawn(&self, name: &str, cmd: &mut Command) -> Child {
        let out = std::fs::File::create(self.dir.path().join(format!("{name}.out")))
            .expect("a daemon's output file");
        let err = out.try_clone().expect("a second handle");
        self.env(cmd)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("start {name}: {e}"))
    }

    /// This cluster's configuration for `cmd`, and none of the variables Slurm sets
    /// inside a job (the test may itself run in one) or reads as sbatch's options.
    fn env<'a>(&self, cmd: &'a mut Command) -> &'a mut Command {
        for (key, _) in std::env::vars_os() {
            let k = key.to_string_lossy();
            if ["SLURM_", "SBATCH_", "SALLOC_", "SRUN_"]
                .iter()
                .any(|p| k.starts_with(p))
            {
                cmd.env_remove(&key);
            }
        }
        cmd.env("SLURM_CONF", &self.conf)
    }

    fn command(&self, tool: &Path) -> Command {
        let mut cmd = Command::new(tool);
        self.env(&mut cmd);
        cmd
    }

    /// Submit `script` with `args` and the environment `vars` (sbatch copies its whole
    /// environment into the job, `--export=ALL`); returns the array's job id.
    fn sbatch(&self, script: &Path, args: &[String], vars: &[(&str, &OsStr)]) -> String {
        let mut cmd = self.command(&self.tools.sbatch);
        for key in [
            "DRILLID_WORKER_TOKEN",
            "DRILLID_CLIENT_TOKEN",
            "DRILLID_COORDINATOR",
        ] {
            cmd.env_remove(key);
        }
        cmd.arg("--parsable").args(args).arg(script);
        for (k, v) in vars {
            cmd.env(k, v);
        }
        let out = run(&mut cmd);
        assert!(
            out.status.success(),
            "sbatch failed: {}{}\n{}",
            stdout(&out),
            String::from_utf8_lossy(&out.stderr),
            self.logs()
        );
        let id = stdout(&out)
            .trim()
            .split(';')
            .next()
            .unwrap_or_default()
            .to_string();
        assert!(
            !id.is_empty() && id.bytes().all(|b| b.is_ascii_digit()),
            "sbatch --parsable printed {:?}",
            stdout(&out)
        );
        self.arrays.borrow_mut().push(id.clone());
        id
    }

    /// `scancel ARRAY`: Slurm sends SIGTERM to every process of each task's job, and
    /// SIGKILL after KillWait.
    fn scancel(&self, array: &str) {
        let out = run(self.command(&self.tools.scancel).arg(array));
        assert!(
            out.status.success(),
            "scancel {array}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// The array's tasks still queued, running or completing (`squeue`).
    fn queued(&self, array: &str) -> Vec<String> {
        let out = run(self
            .command(&self.tools.squeue)
            .args(["-h", "-r", "-j", array, "-o", "%i %T"]));
        stdout(&out).lines().map(str::to_string).collect()
    }

    /// Wait until the array has left the queue (every task ended, its step cleaned up);
    /// returns how long that took.
    fn wait_gone(&self, array: &str, timeout: Duration) -> Duration {
        let t0 = Instant::now();
        wait_for(timeout, Duration::from_millis(250), || {
            self.queued(array).is_empty().then_some(())
        })
        .unwrap_or_else(|| {
            panic!(
                "array {array} still queued after {timeout:?}: {:?}\n{}",
                self.queued(array),
                self.logs()
            )
        });
        t0.elapsed()
    }

    /// Every task of an ended array with its state and exit code (`scontrol show job`;
    /// `ExitCode=STATUS:SIGNAL`, so 0:0 is an exit with status 0, not killed).
    fn tasks(&self, array: &str) -> Vec<ArrayTask> {
        let out = run(self
            .command(&self.tools.scontrol)
            .args(["-o", "show", "job", array]));
        let mut tasks: Vec<ArrayTask> = stdout(&out)
            .lines()
            .map(|line| {
                let field = |key: &str| {
                    line.split_whitespace()
                        .find_map(|kv| kv.strip_prefix(key))
                        .unwrap_or_default()
                        .to_string()
                };
                ArrayTask {
                    task: field("ArrayTaskId=").parse().unwrap_or(u32::MAX),
                    state: field("JobState="),
                    exit_code: field("ExitCode="),
                }
            })
            .collect();
        tasks.sort_by_key(|t| t.task);
        tasks
    }

    /// The daemons' output and the tails of Slurm's logs, for failure messages.
    fn logs(&self) -> String {
        let mut text = String::new();
        for name in [
            "munged.out",
            "slurmctld.out",
            "slurmd.out",
            "slurmctld.log",
            "slurmd.log",
        ] {
            let body = std::fs::read_to_string(self.dir.path().join(name)).unwrap_or_default();
            let lines: Vec<&str> = body.lines().collect();
            let tail = lines[lines.len().saturating_sub(30)..].join("\n");
            text.push_str(&format!("--- {name}\n{tail}\n"));
        }
        text
    }

    /// Processes other than this one whose environment holds this cluster's
    /// `SLURM_CONF` (slurmd passes its own environment to the job steps it starts, and
    /// sbatch's reaches the jobs).
    fn processes_of_this_cluster(&self) -> Vec<u32> {
        let entry = format!("SLURM_CONF={}", self.conf.display()).into_bytes();
        let me = std::process::id();
        proc_pids()
            .into_iter()
            .filter(|&pid| pid != me)
            .filter(|&pid| {
                std::fs::read(format!("/proc/{pid}/environ"))
                    .is_ok_and(|env| env.split(|&b| b == 0).any(|kv| kv == entry))
            })
            .collect()
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        // The jobs first, while slurmctld and slurmd still run: a job step outlives a
        // stopped slurmd.
        let arrays = self.arrays.borrow().clone();
        if !arrays.is_empty() {
            let _ = self
                .command(&self.tools.scancel)
                .args(&arrays)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status();
            let _ = wait_for(Duration::from_secs(45), Duration::from_millis(250), || {
                arrays
                    .iter()
                    .all(|a| self.queued(a).is_empty())
                    .then_some(())
            });
        }
        for (name, child) in self.daemons.iter_mut().rev() {
            sigterm(child);
            if wait_exit(child, Duration::from_secs(15)).is_none() {
                eprintln!("{name} (pid {}) ignored SIGTERM: killed", child.id());
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        for pid in self.processes_of_this_cluster() {
            eprintln!("killing pid {pid}, left behind by this test's Slurm");
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        }
    }
}

/// Every pid in /proc.
fn proc_pids() -> Vec<u32> {
    std::fs::read_dir("/proc")
        .map(|entries| {
            entries
                .flatten()
                .filter_map(|e| e.file_name().to_str()?.parse().ok())
                .collect()
        })
        .unwrap_or_default()
}

/// A running worker of an array, as /proc shows it.
struct WorkerProcess {
    pid: u32,
    task: String,
    parent: String,
    environ: Vec<u8>,
    cmdline: Vec<u8>,
}

/// The processes running the worker binary `bin` (argv[0], as the script's `exec` gave
/// it) inside array `array` (`SLURM_ARRAY_JOB_ID` of their environment: other tests
/// run the same binary outside Slurm).
fn workers_of(bin: &Path, array: &str) -> Vec<WorkerProcess> {
    let argv0 = bin.as_os_str().as_encoded_bytes();
    let array_entry = format!("SLURM_ARRAY_JOB_ID={array}").into_bytes();
    let mut found = Vec::new();
    for pid in proc_pids() {
        let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        if cmdline.split(|&b| b == 0).next() != Some(argv0) {
            continue;
        }
        let Ok(environ) = std::fs::read(format!("/proc/{pid}/environ")) else {
            continue;
        };
        let entries: Vec<&[u8]> = environ.split(|&b| b == 0).collect();
        if !entries.contains(&array_entry.as_slice()) {
            continue;
        }
        let task = entries
            .iter()
            .find_map(|kv| kv.strip_prefix(b"SLURM_ARRAY_TASK_ID="))
            .map(|v| String::from_utf8_lossy(v).into_owned())
            .unwrap_or_default();
        let ppid = std::fs::read_to_string(format!("/proc/{pid}/status"))
            .ok()
            .and_then(|s| {
                s.lines()
                    .find_map(|l| l.strip_prefix("PPid:"))
                    .map(|v| v.trim().to_string())
            })
            .unwrap_or_default();
        let parent = std::fs::read(format!("/proc/{ppid}/cmdline"))
            .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
            .unwrap_or_default();
        found.push(WorkerProcess {
            pid,
            task,
            parent,
            environ,
            cmdline,
        });
    }
    found.sort_by(|a, b| a.task.cmp(&b.task));
    found
}

fn contains(haystack: &[u8], needle: &[u8]) -> bool {
    haystack.windows(needle.len()).any(|w| w == needle)
}

/// Every file under `dir` whose bytes contain `needle`.
fn files_containing(dir: &Path, needle: &[u8]) -> Vec<PathBuf> {
    let mut hits = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return hits;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(kind) = entry.file_type() else {
            continue;
        };
        if kind.is_dir() {
            hits.extend(files_containing(&path, needle));
        } else if kind.is_file() && std::fs::read(&path).is_ok_and(|bytes| contains(&bytes, needle))
        {
            hits.push(path);
        }
    }
    hits
}

/// The output files of an array's two tasks (`--output=DIR/worker-%A_%a.log`).
fn outputs(dir: &Path, array: &str) -> Vec<(PathBuf, String)> {
    (0..2)
        .map(|task| {
            let path = dir.join(format!("worker-{array}_{task}.log"));
            let text = std::fs::read_to_string(&path).unwrap_or_default();
            (path, text)
        })
        .collect()
}

/// The messages of a worker's JSON log lines (Slurm's own lines are not JSON).
fn messages(text: &str) -> Vec<Value> {
    text.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .collect()
}

/// Whether a log line's message starts with `start`.
fn has_message(text: &str, start: &str) -> bool {
    messages(text).iter().any(|m| {
        m["fields"]["message"]
            .as_str()
            .is_some_and(|t| t.starts_with(start))
    })
}

/// The last 40 lines of each output file of the array, for failure messages.
fn all_outputs(dir: &Path, array: &str) -> String {
    outputs(dir, array)
        .into_iter()
        .map(|(p, t)| {
            let lines: Vec<&str> = t.lines().collect();
            let tail = lines[lines.len().saturating_sub(40)..].join("\n");
            format!("--- {} (last 40 lines)\n{tail}\n", p.display())
        })
        .collect()
}

/// Poll the job until it is done (failing on failed/cancelled, on the timeout, or when
/// the array has been gone for 20 s while the job still waits for realizations);
/// returns how long it took.
fn wait_done(http: &Http, id: &str, slurm: &Slurm, array: &str, dir: &Path) -> Duration {
    let t0 = Instant::now();
    let mut gone_since: Option<Instant> = None;
    let mut last_squeue = Instant::now();
    let job = wait_for(JOB_TIMEOUT, Duration::from_millis(250), || {
        let job = http.job(id);
        let state = job["state"].as_str().expect("state").to_string();
        match state.as_str() {
            "done" => return Some(job),
            "failed" | "cancelled" => {
                panic!("job ended {state}: {job}\n{}", all_outputs(dir, array))
            }
            _ => {}
        }
        // Without workers an `analyzing` job still ends; a `running` one never does.
        if last_squeue.elapsed() >= Duration::from_secs(1) {
            last_squeue = Instant::now();
            if state != "analyzing" && slurm.queued(array).is_empty() {
                let since = *gone_since.get_or_insert_with(Instant::now);
                assert!(
                    since.elapsed() < Duration::from_secs(20),
                    "array {array} ended, job still {state}: {job}\n{}\n{}",
                    all_outputs(dir, array),
                    slurm.logs()
                );
            } else {
                gone_since = None;
            }
        }
        None
    })
    .unwrap_or_else(|| {
        panic!(
            "job {id} not done in {JOB_TIMEOUT:?}: {}\n{}",
            http.job(id),
            all_outputs(dir, array)
        )
    });
    assert_eq!(
        job["progress"]["realizations_done"], job["progress"]["realizations_planned"],
        "a done job has every planned realization: {job}"
    );
    t0.elapsed()
}

/// The worker processes of `array` once both tasks run: started by slurmstepd, the
/// token in neither their environment nor their command line, only its file's path.
fn check_running_workers(
    worker_bin: &Path,
    array: &str,
    token: &str,
    token_file: &Path,
    slurm: &Slurm,
) {
    let workers = wait_for(Duration::from_secs(60), Duration::from_millis(100), || {
        let w = workers_of(worker_bin, array);
        (w.len() == 2).then_some(w)
    })
    .unwrap_or_else(|| {
        panic!(
            "two workers of array {array} not found in /proc: {} found; squeue {:?}\n{}",
            workers_of(worker_bin, array).len(),
            slurm.queued(array),
            slurm.logs()
        )
    });
    let file_entry = format!("DRILLID_WORKER_TOKEN_FILE={}", token_file.display()).into_bytes();
    for (w, task) in workers.iter().zip(["0", "1"]) {
        assert_eq!(w.task, task, "the workers are the array's tasks 0 and 1");
        assert!(
            w.parent.starts_with("slurmstepd"),
            "worker pid {} of task {task} was started by {:?}, not slurmstepd",
            w.pid,
            w.parent
        );
        assert!(
            !contains(&w.environ, token.as_bytes()),
            "the token is in /proc/{}/environ of task {task}",
            w.pid
        );
        assert!(
            !contains(&w.cmdline, token.as_bytes()),
            "the token is in /proc/{}/cmdline of task {task}",
            w.pid
        );
        let entries: Vec<&[u8]> = w.environ.split(|&b| b == 0).collect();
        assert!(
            entries.contains(&file_entry.as_slice()),
            "task {task}: DRILLID_WORKER_TOKEN_FILE is not in its environment"
        );
        assert!(
            !entries
                .iter()
                .any(|kv| kv.starts_with(b"DRILLID_WORKER_TOKEN=")),
            "task {task}: DRILLID_WORKER_TOKEN is in its environment"
        );
        let cmdline = String::from_utf8_lossy(&w.cmdline).replace('\0', " ");
        assert!(
            cmdline.contains(&format!("--token-file {}", token_file.display())),
            "task {task} runs {cmdline}"
        );
    }
    // sbatch's copy of the job's environment and script, in Slurm's state and spool.
    let leaked = files_containing(slurm.dir.path(), token.as_bytes());
    assert!(
        leaked.is_empty(),
        "the token is in Slurm's files: {leaked:?}"
    );
}

/// The array ended with both tasks in `state`, each having exited with status 0.
fn assert_tasks_exited_0(slurm: &Slurm, array: &str, state: &str, dir: &Path) {
    let tasks = slurm.tasks(array);
    let expected: Vec<ArrayTask> = (0..2)
        .map(|task| ArrayTask {
            task,
            state: state.to_string(),
            exit_code: "0:0".to_string(),
        })
        .collect();
    assert_eq!(
        tasks,
        expected,
        "array {array}:\n{}",
        all_outputs(dir, array)
    );
}

/// No output file of the array holds the token.
fn assert_token_not_in_outputs(dir: &Path, array: &str, token: &str) {
    for (path, text) in outputs(dir, array) {
        assert!(!text.is_empty(), "{} is empty or missing", path.display());
        assert!(!text.contains(token), "the token is in {}", path.display());
    }
}

#[test]
fn a_slurm_job_array_finishes_jobs_drains_on_scancel_and_never_sees_the_token() {
    let Some(tools) = Tools::find() else {
        return;
    };
    if !running_as_root() {
        return;
    }
    let t_start = Instant::now();
    let slurm = Slurm::start(tools);
    eprintln!(
        "slurm: munged, slurmctld and slurmd up, node idle, in {:.1} s",
        t_start.elapsed().as_secs_f64()
    );

    let b = bins();
    let dir = TempDir::new("slurm-job");
    let db = dir.path().join("db.sqlite");
    // The worker token, in a file only its owner reads (docs/deploy.md, "Tokens and
    // certificates"); distinctive enough that finding it anywhere means a leak.
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let token = format!("slurm-worker-token-{nanos:x}-{:x}", std::process::id());
    let token_file = dir.path().join("worker-token");
    std::fs::write(&token_file, format!("{token}\n")).expect("the token file");
    set_mode(&token_file, 0o600);
    let token_arg = token_file.to_str().expect("a UTF-8 temporary path");
    let c = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--worker-token-file", token_arg],
    );
    let http = c.client();
    // The worker protocol wants the token: what the workers below do, they did with the
    // file's token.
    let anonymous = FakeWorker::new(&http, "no-token").claim();
    assert_eq!(
        anonymous.status,
        401,
        "a claim without the token: {}",
        anonymous.text()
    );

    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the repository")
        .join("deploy/slurm/worker-array.sbatch");
    // The script's defaults (200 tasks of 8 CPUs, 4 h) overridden for one small node.
    let args = [
        "--array=0-1".to_string(),
        "--cpus-per-task=1".to_string(),
        "--mem-per-cpu=256M".to_string(),
        "--time=10".to_string(),
        format!("--chdir={}", dir.path().display()),
        format!("--output={}/worker-%A_%a.log", dir.path().display()),
    ];
    let vars: [(&str, &OsStr); 4] = [
        ("DRILLID_COORDINATOR", OsStr::new(&c.url)),
        ("DRILLID_WORKER_BIN", b.worker.as_os_str()),
        ("DRILLID_WORKER_TOKEN_FILE", token_file.as_os_str()),
        ("RUST_LOG", OsStr::new("info")),
    ];

    // 1. A job finished by one array.
    let id = http.submit(SPEC);
    let array = slurm.sbatch(&script, &args, &vars);
    check_running_workers(&b.worker, &array, &token, &token_file, &slurm);
    let wall = wait_done(&http, &id, &slurm, &array, dir.path());
    eprintln!(
        "slurm: job 1 done in {:.1} s (array {array})",
        wall.as_secs_f64()
    );
    // --exit-when-idle: the workers leave once no job is active.
    slurm.wait_gone(&array, Duration::from_secs(60));
    assert_tasks_exited_0(&slurm, &array, "COMPLETED", dir.path());
    assert_token_not_in_outputs(dir.path(), &array, &token);
    for (path, text) in outputs(dir.path(), &array) {
        assert!(
            has_message(&text, "no work left; exiting (--exit-when-idle)"),
            "{}:\n{text}",
            path.display()
        );
    }
    let t_ref = Instant::now();
    assert_result_is_reference(&http, &id, SPEC);
    eprintln!(
        "slurm: job 1's result = identify() byte for byte (identify: {:.1} s)",
        t_ref.elapsed().as_secs_f64()
    );

    // 2. A job whose array is cancelled halfway, then finished by another array.
    let id2 = http.submit(&SPEC2);
    let t_job2 = Instant::now();
    let cancelled = slurm.sbatch(&script, &args, &vars);
    check_running_workers(&b.worker, &cancelled, &token, &token_file, &slurm);
    let stored = wait_for(JOB_TIMEOUT, Duration::from_millis(100), || {
        let job = http.job(&id2);
        let done = job["progress"]["realizations_done"].as_i64()?;
        (job["state"] == "running" && done >= 200).then_some(done)
    })
    .unwrap_or_else(|| panic!("job 2 never had 200 realizations: {}", http.job(&id2)));
    slurm.scancel(&cancelled);
    let drain = slurm.wait_gone(&cancelled, Duration::from_secs(60));
    eprintln!(
        "slurm: array {cancelled} cancelled at {stored} realizations stored, gone {:.1} s later",
        drain.as_secs_f64()
    );
    // Each worker got SIGTERM, drained and exited with status 0 (ExitCode 0:0, not
    // 0:15 or 0:9): Slurm's SIGKILL after KillWait was not needed.
    assert_tasks_exited_0(&slurm, &cancelled, "CANCELLED", dir.path());
    assert_token_not_in_outputs(dir.path(), &cancelled, &token);
    let mut handed_back: Vec<i64> = Vec::new();
    for (path, text) in outputs(dir.path(), &cancelled) {
        for message in ["signal: draining", "drained; exiting"] {
            assert!(
                has_message(&text, message),
                "{} lacks {message:?}:\n{text}",
                path.display()
            );
        }
        assert!(
            !has_message(&text, "second signal"),
            "{}: a second signal\n{text}",
            path.display()
        );
        handed_back.extend(messages(&text).iter().filter_map(|m| {
            (m["fields"]["message"] == "handing the batch back (draining)")
                .then(|| m["fields"]["batch"].as_i64())
                .flatten()
        }));
    }
    // Nothing may wait for a lease to expire: every batch is pending, done or cancelled,
    // in the database and in /metrics (its counts move with every committed write,
    // ARCHITECTURE.md). A request a worker sent just before exiting may still be in the
    // coordinator's hands for a moment, so the counts are read after 2 s.
    std::thread::sleep(Duration::from_secs(2));
    let leased = query(
        &db,
        "SELECT id, attempt, lease_owner FROM batches WHERE state = 'leased'",
    );
    assert!(
        leased.is_empty(),
        "after the drain, batches still leased (id, attempt, owner): {leased:?}\n{}",
        all_outputs(dir.path(), &cancelled)
    );
    // /metrics counts from memory what the database holds; a difference is a committed
    // write whose count was lost (e.g. a request dropped when its client went away).
    let metric = http.metric("drillid_batches{state=\"leased\"}");
    assert_eq!(
        metric,
        Some(0.0),
        "/metrics counts leased batches that the database does not have\n{}",
        all_outputs(dir.path(), &cancelled)
    );
    let job = http.job(&id2);
    assert_eq!(job["state"], "running", "{job}");
    let (done, planned) = (
        job["progress"]["realizations_done"].as_i64().unwrap(),
        job["progress"]["realizations_planned"].as_i64().unwrap(),
    );
    assert!(
        stored <= done && done < planned,
        "after the cancel: {done} of {planned} stored (≥ {stored} before): {job}"
    );

    let resumed = slurm.sbatch(&script, &args, &vars);
    check_running_workers(&b.worker, &resumed, &token, &token_file, &slurm);
    wait_done(&http, &id2, &slurm, &resumed, dir.path());
    eprintln!(
        "slurm: job 2 done {:.1} s after its first sbatch (array {resumed})",
        t_job2.elapsed().as_secs_f64()
    );
    slurm.wait_gone(&resumed, Duration::from_secs(60));
    assert_tasks_exited_0(&slurm, &resumed, "COMPLETED", dir.path());
    assert_token_not_in_outputs(dir.path(), &resumed, &token);
    assert_result_is_reference(&http, &id2, SPEC2.as_str());
    assert_prefixes_stored_once(&db, &id2);
    // The batches handed back on the cancel were run again, by a later claim.
    for batch in &handed_back {
        let row = query(
            &db,
            &format!("SELECT state, attempt FROM batches WHERE id = {batch}"),
        );
        assert_eq!(row.len(), 1, "batch {batch}");
        assert!(
            row[0][1].int() >= 2 || row[0][0].text() == "cancelled",
            "batch {batch} handed back and not claimed again: {row:?}"
        );
    }
    eprintln!(
        "slurm: {} batches handed back on the cancel; whole test {:.1} s",
        handed_back.len(),
        t_start.elapsed().as_secs_f64()
    );
}
