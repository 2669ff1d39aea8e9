//! What the CLI tests share: the binary, a child that cannot outlive its test, and the lines of
//! a child's pipe read with a deadline, so that a regression that silences the binary fails
//! the test instead of hanging the suite.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::Duration;

/// How long a test waits for the next line of a child before it fails: a guard against a hung
/// binary, never a synchronisation (the child's line is what the test waits for).
pub const PATIENCE: Duration = Duration::from_secs(60);

/// The `tandem` binary under test.
pub fn tandem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
}

/// A child process killed and reaped when the test ends, however it ends.
pub struct Running {
    /// The child.
    pub child: Child,
    reaped: bool,
}

impl Running {
    /// Spawns `command`.
    pub fn spawn(command: &mut Command) -> Running {
        Running {
            child: command.spawn().unwrap(),
            reaped: false,
        }
    }

    /// The child's stdout as [`Lines`] (spawned with `Stdio::piped()`).
    pub fn stdout(&mut self) -> Lines {
        Lines::of(self.child.stdout.take().expect("stdout piped"))
    }

    /// The child's stderr as [`Lines`] (spawned with `Stdio::piped()`).
    pub fn stderr(&mut self) -> Lines {
        Lines::of(self.child.stderr.take().expect("stderr piped"))
    }

    /// The child's process id, for signals.
    pub fn pid(&self) -> nix::unistd::Pid {
        nix::unistd::Pid::from_raw(i32::try_from(self.child.id()).unwrap())
    }

    /// Sends `signal` to the child.
    pub fn signal(&self, signal: nix::sys::signal::Signal) {
        nix::sys::signal::kill(self.pid(), signal).unwrap();
    }

    /// Waits for the child to exit (after a signal or at the end of its run), at most
    /// [`PATIENCE`]; its exit code (`None` when a signal ended it).
    pub fn wait(&mut self) -> Option<i32> {
        use nix::sys::wait::{WaitStatus, waitpid};
        let pid = self.pid();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            let _ = tx.send(waitpid(pid, None));
        });
        let status = rx
            .recv_timeout(PATIENCE)
            .unwrap_or_else(|_| panic!("the child did not exit within {PATIENCE:?}"));
        self.reaped = true;
        match status.unwrap() {
            WaitStatus::Exited(_, code) => Some(code),
            _ => None,
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        // A child reaped by `wait` is gone: its pid may belong to another process by now.
        if !self.reaped {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The lines of a child's stdout or stderr, read on a thread of their own.
pub struct Lines {
    rx: Receiver<String>,
    seen: String,
}

impl Lines {
    /// Starts reading `pipe` (a child's `stdout.take()` or `stderr.take()`).
    pub fn of(pipe: impl Read + Send + 'static) -> Lines {
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Lines {
            rx,
            seen: String::new(),
        }
    }

    /// The next line, or `None` once the pipe has closed. Fails the test after [`PATIENCE`]
    /// without a line.
    pub fn next_line(&mut self) -> Option<String> {
        match self.rx.recv_timeout(PATIENCE) {
            Ok(line) => {
                self.seen.push_str(&line);
                self.seen.push('\n');
                Some(line)
            }
            Err(RecvTimeoutError::Disconnected) => None,
            Err(RecvTimeoutError::Timeout) => {
                panic!("no line for {PATIENCE:?}; so far:\n{}", self.seen)
            }
        }
    }

    /// The lines up to and including the first that contains `what`. Fails the test when the
    /// pipe closes first or a line takes longer than [`PATIENCE`].
    pub fn until(&mut self, what: &str) -> String {
        let mut lines = String::new();
        loop {
            let Some(line) = self.next_line() else {
                panic!("no `{what}` before the end; so far:\n{}", self.seen);
            };
            lines.push_str(&line);
            lines.push('\n');
            if line.contains(what) {
                return lines;
            }
        }
    }

    /// Every remaining line, until the pipe closes.
    pub fn rest(&mut self) -> Vec<String> {
        std::iter::from_fn(|| self.next_line()).collect()
    }

    /// Every line read so far.
    pub fn seen(&self) -> &str {
        &self.seen
    }
}
