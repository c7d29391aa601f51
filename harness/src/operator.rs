//! The person at the bench: what a session on hardware shows the operator (cues, countdowns,
//! warnings), the confirmation asked before the exo is armed, and the stop key.
//!
//! A session talks to an [`Operator`], so the terminal is one implementation among others: a
//! test plays the operator (and the subject who follows the cues) through the same trait.
//! [`Terminal`] is the real one: lines on stderr, the confirmation read from stdin (refused
//! when stdin is not a terminal, unless `--yes` answered it in advance), and, while the
//! session runs, stdin in a non-canonical mode where `q` or space stops the session
//! ([`KeyWatch`]); the terminal's settings are restored when the watch ends, however the
//! session ended (drop).

use std::io::IsTerminal;
use std::os::fd::{AsFd, OwnedFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use kneexo_protocol::sim::Motion;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::termios::{self, LocalFlags, SetArg, Termios};

/// The keys that stop a session, besides Ctrl-C.
pub const STOP_KEYS: &[u8] = b"q ";

/// How often the key watch looks at its flag to end, ms.
const KEY_POLL_MS: u16 = 50;

/// The answer to "arm the exo?".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Confirmation {
    /// Go ahead.
    Yes,
    /// Do not arm.
    No,
    /// Nobody can answer (stdin is not a terminal) and nobody answered in advance.
    NoOneToAsk,
}

/// The operator of a session on hardware.
pub trait Operator {
    /// Shows a line (a cue, a countdown, a warning).
    fn say(&mut self, line: &str);
    /// Shows a movement cue; the default says it as a line.
    fn cue(&mut self, motion: Motion, duration_s: f64) {
        self.say(&format!(
            ">>> {} now ({duration_s:.1} s)",
            crate::session::motion_name(motion).to_uppercase()
        ));
    }
    /// Asks whether the exo may be armed.
    fn confirm(&mut self, question: &str) -> Confirmation;
    /// The session is about to run: from now on the stop key works.
    fn begin(&mut self) {}
    /// The session ended (however it ended): the terminal is the operator's again.
    fn end(&mut self) {}
    /// Whether the operator asked to stop since the session began.
    fn stop_requested(&mut self) -> bool;
}

/// The terminal: stderr for lines, stdin for the confirmation and the stop key.
#[derive(Default)]
pub struct Terminal {
    /// The confirmation was given on the command line (`--yes`).
    pub yes: bool,
    watch: Option<KeyWatch>,
}

impl Terminal {
    /// A terminal operator; `yes`: arm without asking.
    pub fn new(yes: bool) -> Terminal {
        Terminal { yes, watch: None }
    }
}

impl Operator for Terminal {
    fn say(&mut self, line: &str) {
        eprintln!("{line}");
    }

    fn confirm(&mut self, question: &str) -> Confirmation {
        if self.yes {
            return Confirmation::Yes;
        }
        let stdin = std::io::stdin();
        if !stdin.is_terminal() {
            return Confirmation::NoOneToAsk;
        }
        eprint!("{question} [y/N] ");
        let mut answer = String::new();
        match stdin.read_line(&mut answer) {
            Ok(_) if matches!(answer.trim(), "y" | "Y" | "yes" | "YES" | "Yes") => {
                Confirmation::Yes
            }
            _ => Confirmation::No,
        }
    }

    fn begin(&mut self) {
        let stdin = std::io::stdin();
        if !stdin.is_terminal() {
            return;
        }
        match stdin
            .as_fd()
            .try_clone_to_owned()
            .map_err(|e| e.to_string())
            .and_then(|fd| KeyWatch::start(fd).map_err(|e| e.to_string()))
        {
            Ok(w) => {
                eprintln!("press q or space to stop (Ctrl-C too)");
                self.watch = Some(w);
            }
            Err(e) => tracing::warn!("the stop key is not available (Ctrl-C is): {e}"),
        }
    }

    fn end(&mut self) {
        self.watch = None;
    }

    fn stop_requested(&mut self) -> bool {
        self.watch.as_ref().is_some_and(KeyWatch::pressed)
    }
}

/// A terminal in non-canonical, no-echo mode (signals still on: Ctrl-C stays Ctrl-C) with a
/// thread watching for a stop key; the terminal's settings come back when it is dropped.
pub struct KeyWatch {
    fd: OwnedFd,
    saved: Termios,
    pressed: Arc<AtomicBool>,
    done: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl KeyWatch {
    /// Starts watching the terminal `fd`.
    pub fn start(fd: OwnedFd) -> Result<KeyWatch, nix::Error> {
        let reader = fd
            .try_clone()
            .map_err(|e| nix::Error::from_raw(e.raw_os_error().unwrap_or(nix::libc::EBADF)))?;
        let saved = termios::tcgetattr(&fd)?;
        let mut keys = saved.clone();
        keys.local_flags
            .remove(LocalFlags::ICANON | LocalFlags::ECHO);
        termios::tcsetattr(&fd, SetArg::TCSANOW, &keys)?;
        let pressed = Arc::new(AtomicBool::new(false));
        let done = Arc::new(AtomicBool::new(false));
        let (p, d) = (pressed.clone(), done.clone());
        let thread = std::thread::spawn(move || watch_keys(reader, &p, &d));
        Ok(KeyWatch {
            fd,
            saved,
            pressed,
            done,
            thread: Some(thread),
        })
    }

    /// Whether a stop key was pressed.
    pub fn pressed(&self) -> bool {
        self.pressed.load(Ordering::SeqCst)
    }
}

fn watch_keys(fd: OwnedFd, pressed: &AtomicBool, done: &AtomicBool) {
    let mut buf = [0u8; 16];
    while !done.load(Ordering::SeqCst) {
        let mut fds = [PollFd::new(fd.as_fd(), PollFlags::POLLIN)];
        match poll(&mut fds, PollTimeout::from(KEY_POLL_MS)) {
            Ok(0) => continue,
            Ok(_) => {}
            Err(nix::Error::EINTR) => continue,
            Err(_) => return,
        }
        match nix::unistd::read(&fd, &mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => {
                if buf[..n].iter().any(|b| STOP_KEYS.contains(b)) {
                    pressed.store(true, Ordering::SeqCst);
                }
            }
        }
    }
}

impl Drop for KeyWatch {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Err(e) = termios::tcsetattr(&self.fd, SetArg::TCSANOW, &self.saved) {
            tracing::warn!("could not restore the terminal's settings: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a pseudo-terminal: the watch turns off line editing and echo, sees `q`, and puts the
    /// terminal back as it was when dropped.
    #[test]
    fn the_key_watch_sees_q_and_restores_the_terminal() {
        let pty = nix::pty::openpty(None, None).expect("a pseudo-terminal");
        let before = termios::tcgetattr(&pty.slave).unwrap();
        assert!(before.local_flags.contains(LocalFlags::ICANON));
        let watch = KeyWatch::start(pty.slave.try_clone().unwrap()).unwrap();
        let during = termios::tcgetattr(&pty.slave).unwrap();
        assert!(
            !during
                .local_flags
                .contains(LocalFlags::ICANON | LocalFlags::ECHO)
        );
        assert!(
            during.local_flags.contains(LocalFlags::ISIG),
            "Ctrl-C stays a signal"
        );
        assert!(!watch.pressed());
        nix::unistd::write(&pty.master, b"x").unwrap();
        std::thread::sleep(std::time::Duration::from_millis(200));
        assert!(!watch.pressed(), "another key does not stop");
        nix::unistd::write(&pty.master, b"q").unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while !watch.pressed() {
            assert!(std::time::Instant::now() < deadline, "q was not seen");
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        drop(watch);
        let after = termios::tcgetattr(&pty.slave).unwrap();
        assert_eq!(after.local_flags, before.local_flags);
    }
}
