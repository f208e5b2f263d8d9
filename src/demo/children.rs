//! The demo's child processes (`rovctl sim`, `rovctl run`): started from the current executable, their
//! output in log files, and always stopped: SIGTERM, a grace period, then SIGKILL.
//!
//! Belt and braces for the paths the demo cannot see: each child runs in its own process group (so a
//! Ctrl-C in the terminal reaches only the demo, which then stops the daemon *before* the plant, letting
//! the daemon restore the plant's parameters), on Linux the kernel sends it SIGTERM if the demo dies
//! (PR_SET_PDEATHSIG), and dropping a [`ChildProc`] kills it.

use anyhow::{anyhow, Context};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncRead, BufReader};
use tokio::process::{Child, ChildStdout, Command};

/// A running child.
pub struct ChildProc {
    pub name: &'static str,
    child: Child,
    pub log: PathBuf,
    exited: Option<ExitStatus>,
}

/// How a child ended when asked to stop.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Stopped {
    /// It had already exited on its own.
    Before(ExitStatus),
    /// It exited within the grace period after SIGTERM.
    Terminated(ExitStatus),
    /// It was still running after the grace period and was killed.
    Killed,
}

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stopped::Before(s) => write!(f, "had already exited ({s})"),
            Stopped::Terminated(s) => write!(f, "{s} after SIGTERM"),
            Stopped::Killed => write!(f, "killed: still running after the SIGTERM grace period"),
        }
    }
}

impl ChildProc {
    /// Starts `exe args…` with stderr (and stdout unless `pipe_stdout`) appended to `log`.
    pub fn spawn(
        name: &'static str,
        exe: &Path,
        args: &[String],
        log: &Path,
        pipe_stdout: bool,
    ) -> anyhow::Result<(Self, Option<ChildStdout>)> {
        let file = File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
        let stdout = if pipe_stdout {
            Stdio::piped()
        } else {
            Stdio::from(file.try_clone()?)
        };
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(stdout)
            .stderr(Stdio::from(file))
            .kill_on_drop(true);
        detach(&mut cmd);
        let mut child = cmd.spawn().with_context(|| {
            format!("cannot start {name}: {} {}", exe.display(), args.join(" "))
        })?;
        tracing::debug!(
            "{name}: pid {:?}: {} {}",
            child.id(),
            exe.display(),
            args.join(" ")
        );
        let out = child.stdout.take();
        Ok((
            ChildProc {
                name,
                child,
                log: log.to_owned(),
                exited: None,
            },
            out,
        ))
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.id()
    }

    /// The exit status if the child has exited (without waiting).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.exited.is_none() {
            if let Ok(Some(s)) = self.child.try_wait() {
                self.exited = Some(s);
            }
        }
        self.exited
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL and reap.
    pub async fn stop(&mut self, grace: Duration) -> Stopped {
        if let Some(s) = self.exited() {
            return Stopped::Before(s);
        }
        if let Some(pid) = self.pid() {
            terminate(pid);
        }
        match tokio::time::timeout(grace, self.child.wait()).await {
            Ok(Ok(s)) => {
                self.exited = Some(s);
                Stopped::Terminated(s)
            }
            _ => {
                let _ = self.child.kill().await;
                Stopped::Killed
            }
        }
    }

    /// The last `n` lines of the child's log (for an error message).
    pub fn log_tail(&self, n: usize) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }
}

/// Reads lines from a child's stdout until `pick` returns `Some` or `timeout` passes; every line is
/// also appended to `log`. The rest of the output keeps going to `log` in a background task.
pub async fn read_stdout_until<T: Send + 'static>(
    stdout: impl AsyncRead + Unpin + Send + 'static,
    log: &Path,
    timeout: Duration,
    mut pick: impl FnMut(&str) -> Option<T>,
) -> anyhow::Result<T> {
    use std::io::Write;
    let mut lines = BufReader::new(stdout).lines();
    let mut file = std::fs::OpenOptions::new()
        .append(true)
        .open(log)
        .with_context(|| format!("cannot open {}", log.display()))?;
    let found = tokio::time::timeout(timeout, async {
        while let Some(line) = lines.next_line().await? {
            let _ = writeln!(file, "{line}");
            if let Some(v) = pick(&line) {
                return Ok(Some(v));
            }
        }
        Ok::<_, std::io::Error>(None)
    })
    .await;
    let found = match found {
        Err(_) => return Err(anyhow!("no answer within {:.0} s", timeout.as_secs_f64())),
        Ok(Err(e)) => return Err(anyhow!("reading its output: {e}")),
        Ok(Ok(None)) => return Err(anyhow!("it closed its output (exited?)")),
        Ok(Ok(Some(v))) => v,
    };
    tokio::spawn(async move {
        while let Ok(Some(line)) = lines.next_line().await {
            let _ = writeln!(file, "{line}");
        }
    });
    Ok(found)
}

/// Own process group; on Linux, SIGTERM when the demo dies.
fn detach(cmd: &mut Command) {
    #[cfg(unix)]
    {
        cmd.process_group(0);
    }
    #[cfg(target_os = "linux")]
    {
        // SAFETY: the closure runs in the child between fork and exec and only calls prctl(2), which is
        // async-signal-safe; it touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
}

/// Sends SIGTERM to `pid` (on non-Unix hosts there is no SIGTERM: the child is killed on drop).
fn terminate(pid: u32) {
    #[cfg(unix)]
    {
        let Ok(pid) = libc::pid_t::try_from(pid) else {
            return;
        };
        // SAFETY: kill(2) with a pid we spawned and have not reaped (so it cannot have been reused).
        let r = unsafe { libc::kill(pid, libc::SIGTERM) };
        if r != 0 {
            tracing::debug!("SIGTERM to {pid}: {}", std::io::Error::last_os_error());
        }
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
    }
}
