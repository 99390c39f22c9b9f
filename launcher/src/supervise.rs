//! Child processes: spawn, reap, restart, stop. Every child has a handle that is reaped
//! (`waitpid`), so no zombie keeps a shared-memory port open.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

/// A role in the pipeline and the arguments that start it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Role {
    Server,
    Actor(u32),
    Learner,
    Evaluator(u32),
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Server => write!(f, "dataset server"),
            Role::Actor(i) => write!(f, "actor {i}"),
            Role::Learner => write!(f, "learner"),
            Role::Evaluator(i) => write!(f, "evaluation actor {i}"),
        }
    }
}

/// One supervised child.
pub struct Proc {
    pub role: Role,
    child: Child,
    /// Times this role was restarted.
    pub restarts: u32,
    pub exited: Option<ExitStatus>,
}

/// Starts `role` as `<this exe> server|actor|learner|evaluator <config>`, in its own process group (a Ctrl-C in
/// the terminal reaches only the launcher, which stops children in order) and with a parent
/// death signal, so children never outlive a killed launcher.
pub fn spawn(role: Role, config: &Path, restarts: u32) -> Result<Proc> {
    let exe = std::env::current_exe().context("locating the offcomm executable")?;
    let mut cmd = Command::new(exe);
    match &role {
        Role::Server => cmd.arg("server").arg(config),
        Role::Actor(i) => cmd.arg("actor").arg(config).arg("--id").arg(i.to_string()),
        Role::Learner => cmd.arg("learner").arg(config),
        Role::Evaluator(i) => cmd.arg("evaluator").arg(config).arg("--id").arg(i.to_string()),
    };
    cmd.stdin(Stdio::null()).process_group(0);
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd.spawn().with_context(|| format!("starting the {role}"))?;
    Ok(Proc { role, child, restarts, exited: None })
}

impl Proc {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Reaps the child if it has exited; returns its status then.
    pub fn poll(&mut self) -> Result<Option<ExitStatus>> {
        if self.exited.is_none() {
            self.exited = self.child.try_wait().with_context(|| format!("waiting for the {}", self.role))?;
        }
        Ok(self.exited)
    }

    pub fn running(&mut self) -> bool {
        matches!(self.poll(), Ok(None))
    }

    /// Sends SIGTERM (the child finishes its unit of work and exits).
    pub fn terminate(&mut self) {
        if self.running() {
            // SAFETY: plain kill(2) on our own unreaped child's pid.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        }
    }

    /// Waits up to `grace` for the child to exit, then kills it; always reaps it.
    pub fn stop(&mut self, grace: Duration) -> Result<ExitStatus> {
        self.terminate();
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if let Some(s) = self.poll()? {
                return Ok(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let s = self.child.wait().with_context(|| format!("reaping the {}", self.role))?;
        self.exited = Some(s);
        Ok(s)
    }
}

/// "exit code 3" or "killed by signal 9 (SIGKILL)".
pub fn describe(status: ExitStatus) -> String {
    if let Some(code) = status.code() {
        return format!("exit code {code}");
    }
    match status.signal() {
        Some(sig) => format!("killed by signal {sig}{}", signal_name(sig)),
        None => "ended".into(),
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => " (SIGKILL)",
        libc::SIGTERM => " (SIGTERM)",
        libc::SIGSEGV => " (SIGSEGV)",
        libc::SIGABRT => " (SIGABRT)",
        libc::SIGINT => " (SIGINT)",
        _ => "",
    }
}
