//! `gateway stand-in --run-dir DIR --role NAME`: a node named as a remote role, alive
//! while that role is, on this host. The local processes survey nodes by name to tell
//! a dead peer from a slow one; a stand-in lets them do the same across hosts:
//!
//! - the remote role exits cleanly: the gateway sends SIGTERM, the node is removed
//!   (surveyed "exited", as a local peer that finished);
//! - it dies, or its host is lost: the gateway sends SIGKILL, the node is left dead
//!   (surveyed "died", as a local peer that crashed);
//! - the gateway itself dies: the kernel kills every stand-in (`PR_SET_PDEATHSIG`).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use protocol::peers::Role;
use protocol::services::{create_node, deployment_prefix, iox_config, ServiceError};

/// Runs a stand-in of `role` until SIGTERM.
pub fn run(run_dir: &Path, role: &str) -> Result<(), ServiceError> {
    let iox = iox_config(&deployment_prefix(run_dir))?;
    let node = create_node(&iox, role)?;
    // A termination request (SIGTERM, SIGINT) ends the wait; nothing else does.
    while node.wait(Duration::from_millis(100)).is_ok() {}
    Ok(())
}

/// A running stand-in.
pub struct StandIn {
    pub role: Role,
    child: Child,
}

impl StandIn {
    /// Starts the stand-in of `role` for the deployment in `run_dir`.
    pub fn spawn(run_dir: &Path, role: Role) -> std::io::Result<Self> {
        use std::os::unix::process::CommandExt;
        let mut cmd = Command::new(std::env::current_exe()?);
        cmd.arg("stand-in")
            .arg("--run-dir")
            .arg(run_dir)
            .arg("--role")
            .arg(role.node_name())
            .stdin(Stdio::null());
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        Ok(Self {
            role,
            child: cmd.spawn()?,
        })
    }

    /// The remote role left cleanly: remove its node (waits up to 2 s, then kills).
    pub fn leave(mut self) {
        // SAFETY: kill(2) on this process's own unreaped child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        for _ in 0..200 {
            if self.child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The remote role died (or its host is lost): leave its node dead.
    pub fn die(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Whether the stand-in ended on its own (it should not).
    pub fn ended(&mut self) -> bool {
        self.child.try_wait().ok().flatten().is_some()
    }
}
