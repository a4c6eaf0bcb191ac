//! Helpers for the end-to-end tests: run `viwod` and `viwo` as separate processes, the
//! way a user does, and watch their output and the bus.
//!
//! The binaries come from the same target directory as the test executable; `cargo test
//! --workspace` builds them (the daemon and CLI crates have integration tests, which makes
//! cargo build their executables first).

// Test support: a failed expectation here is a failed test, which is what panicking reports.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use viwo_core::time::{Clock, MonotonicClock};

pub mod can;
pub mod vm;

/// Path of a workspace binary: in `$VIWO_BIN_DIR` when set (the HIL guest), else next
/// to the running test executable.
pub fn bin(name: &str) -> PathBuf {
    if let Some(dir) = std::env::var_os("VIWO_BIN_DIR") {
        return PathBuf::from(dir).join(name);
    }
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target profile directory");
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} not found: build the workspace binaries first (`cargo test --workspace` or \
         `cargo build --workspace --bins`)",
        p.display()
    );
    p
}

/// A bus namespace no other test uses.
pub fn namespace(test: &str) -> String {
    format!("hil-{test}-{}", std::process::id())
}

/// A running viwod with its stderr collected line by line.
pub struct Daemon {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    rx: Receiver<String>,
    /// The namespace it publishes in.
    pub namespace: String,
}

impl Daemon {
    /// Starts `viwod` with `args` (plus `--namespace`).
    pub fn spawn(args: &[&str], namespace: &str) -> Daemon {
        Daemon::spawn_env(args, namespace, &[])
    }

    /// Starts `viwod` with `args` and extra environment variables.
    pub fn spawn_env(args: &[&str], namespace: &str, env: &[(&str, &str)]) -> Daemon {
        let mut child = Command::new(bin("viwod"))
            .args(args)
            .envs(env.iter().copied())
            .args(["--namespace", namespace])
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn viwod");
        let stderr = child.stderr.take().expect("stderr piped");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = channel();
        let l2 = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if std::env::var_os("VIWO_TEST_VERBOSE").is_some() {
                    eprintln!("viwod| {line}");
                }
                l2.lock().expect("lines").push(line.clone());
                let _ = tx.send(line);
            }
        });
        Daemon {
            child,
            lines,
            rx,
            namespace: namespace.to_string(),
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits until a stderr line contains `pat`; returns it.
    pub fn wait_for_line(&self, pat: &str, timeout: Duration) -> Option<String> {
        let clock = MonotonicClock::new();
        let end = clock.now_ns() + timeout.as_nanos() as u64;
        loop {
            let now = clock.now_ns();
            if now >= end {
                return None;
            }
            match self.rx.recv_timeout(Duration::from_nanos(end - now)) {
                Ok(l) if l.contains(pat) => return Some(l),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
    }

    /// Every stderr line so far.
    pub fn lines(&self) -> Vec<String> {
        self.lines.lock().expect("lines").clone()
    }

    /// Whether the process is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Sends a signal.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) with our own child's pid and a valid signal number.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// Waits for the process to exit within `timeout`; returns its status and how long
    /// it took.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<(ExitStatus, Duration)> {
        let clock = MonotonicClock::new();
        let start = clock.now_ns();
        while clock.now_ns() - start < timeout.as_nanos() as u64 {
            if let Ok(Some(st)) = self.child.try_wait() {
                return Some((st, Duration::from_nanos(clock.now_ns() - start)));
            }
            // exit status has no event to wait on without a pidfd; poll finely
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if self.is_running() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Runs `viwo` with `args` in `namespace`; returns (status, stdout, stderr).
pub fn viwo(args: &[&str], namespace: &str) -> (ExitStatus, String, String) {
    let out = Command::new(bin("viwo"))
        .args(["--namespace", namespace])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run viwo");
    (
        out.status,
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Parses the summary line of `viwo hz` (`imu: 200.01 Hz over 10.00 s (2000 messages,
/// 0 lost)`) into (rate, messages, lost).
pub fn parse_hz_summary(stdout: &str) -> Option<(f64, u64, u64)> {
    let line = stdout.lines().rev().find(|l| l.contains(" Hz over "))?;
    let rate: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    let inner = line.split('(').nth(1)?;
    let mut it = inner.split_whitespace();
    let msgs: u64 = it.next()?.parse().ok()?;
    let lost: u64 = it.nth(1)?.parse().ok()?;
    Some((rate, msgs, lost))
}

/// `viwo echo TOPIC` in `namespace` in the background, its JSON lines into `out`.
pub fn echo_to_file(namespace: &str, topic: &str, out: &std::path::Path) -> Child {
    Command::new(bin("viwo"))
        .args(["--namespace", namespace, "echo", topic])
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(out).expect("create the echo file"))
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn viwo echo")
}

/// The JSON values of a file of JSON lines (lines that do not parse are skipped: the
/// last one of an echo killed mid-write).
pub fn json_lines(p: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p)
        .expect("read the JSON lines")
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hz_summary_parses() {
        let s = "imu: average rate 200.05 Hz (last 199 messages, total 2000, lost 0)\n\
                 imu: 200.01 Hz over 10.00 s (2000 messages, 3 lost)\n";
        assert_eq!(parse_hz_summary(s), Some((200.01, 2000, 3)));
    }
}
