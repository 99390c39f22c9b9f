//! Helpers: a run folder with a config, the `offcomm` binary under a timeout, and checks of
//! what a run left behind.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_offcomm");

/// A temporary run folder holding `exp.toml`.
pub struct Run {
    pub dir: tempfile::TempDir,
    pub config: PathBuf,
}

impl Run {
    pub fn new(config: &str) -> Run {
        let dir = tempfile::Builder::new().prefix("offcomm-it-").tempdir().unwrap();
        let path = dir.path().join("exp.toml");
        std::fs::write(&path, config).unwrap();
        Run { dir, config: path }
    }

    pub fn out(&self) -> PathBuf {
        self.dir.path().join("out")
    }

    pub fn dataset(&self) -> PathBuf {
        self.out().join("dataset")
    }

    /// `offcomm <cmd> exp.toml --out out <args>`, not yet waited for.
    pub fn spawn(&self, cmd: &str, args: &[&str]) -> Child {
        let mut command = Command::new(BIN);
        // SAFETY: prctl is async-signal-safe. If the test thread dies (a killed test run), the
        // launcher dies with it, and its children follow (their own parent-death signal).
        unsafe {
            command.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        command
            .arg(cmd)
            .arg(&self.config)
            .arg("--out")
            .arg(self.out())
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// Runs to completion within `limit`, or kills it and fails.
    pub fn run(&self, cmd: &str, args: &[&str], limit: Duration) -> Output {
        let child = self.spawn(cmd, args);
        wait_output(child, limit)
    }
}

/// Waits for `child` up to `limit`; on timeout kills it and panics with what it printed.
pub fn wait_output(mut child: Child, limit: Duration) -> Output {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let out = child.wait_with_output().unwrap();
    panic!(
        "timed out after {limit:?}\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Pids of live `offcomm` processes whose command line mentions `needle`.
pub fn processes_mentioning(needle: &Path) -> Vec<u32> {
    let needle = needle.to_string_lossy().into_owned();
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        let state = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        let zombie = state.split(") ").nth(1).is_some_and(|s| s.starts_with('Z'));
        if cmdline.contains(&needle) && !zombie {
            pids.push(pid);
        }
    }
    pids
}

/// Fails if any process of the run in `dir` is still alive (after a short grace for exits
/// already under way), or if the run's transport namespace still holds shared-memory nodes or
/// services (iceoryx2).
pub fn assert_no_leftovers(dir: &Path) {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let left = processes_mentioning(dir);
        if left.is_empty() {
            break;
        }
        assert!(Instant::now() < deadline, "processes left behind: {left:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let resolved = dir.join("out").join("config.toml");
    if resolved.exists() {
        let cfg = offcomm_settings::Config::load(&resolved, &[], None).unwrap();
        let left = offcomm_transport::Transport::new(cfg.transport.clone()).leftovers().unwrap();
        assert!(left.is_empty(), "namespace {} left behind: {left:?}", cfg.transport.namespace);
    }
}

/// Waits until `cond` holds, up to `limit`.
pub fn wait_until(limit: Duration, what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn kill(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a pid we found; at worst it is already gone.
    unsafe { libc::kill(pid as i32, sig) };
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}
