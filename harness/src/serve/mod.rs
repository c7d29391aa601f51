//! `kneexo sim serve`: the virtual exo on wall-clock time behind a pseudo-terminal or a TCP
//! port, byte for byte the device the board is over USB serial, and a second endpoint for the
//! simulator's control channel ([`SimRequest`] in, [`SimReply`] out, framed as on the device
//! link).
//!
//! The same virtual-time core as `--target sim` ([`Rig::period`], one control period of the
//! virtual exo on its serial line), driven by a [`Pacer`]: per period the server takes what
//! the client sent, answers control requests, and runs the period, which carries the client's
//! bytes across the impaired line to the device, ticks firmware and plant, and carries the
//! device's output back at the line's rate; between ticks it carries the line on every
//! [`IO_STEP`] ([`Rig::carry`]), so that bytes cross when a UART would carry them, not once a
//! tick. A client may come and go: while none
//! is connected the device's output is discarded (as a USB serial port that nobody opened
//! does), the heartbeat watchdog makes the device safe, and the next hello opens a new
//! session. Every client starts unconnected: when one arrives (a pty opened, a TCP
//! connection accepted) the device's session ends ([`Exo::end_session`]), so it must say
//! hello before anything else is accepted. A TCP client that arrives while another is
//! connected takes the link over: the takeover is logged and the old client's connection
//! is shut down (it reads end-of-file). TCP listens on loopback unless the options allow a
//! remote address ([`ServeOptions::allow_remote`]). Without a controller on the control
//! channel the subject sits still.
//!
//! With `--firmware ELF` the device under test is the board firmware in the emulator
//! (`crate::targets::avr`) instead of the host core, on the same line and control channel.

pub mod pace;

use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::fd::AsFd;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kneexo_firmware::CONTROL_PERIOD_US;
use kneexo_plant_sim::{Params, PlantError};
use kneexo_protocol::sim::{SimCommand, SimReply, SimRequest};
use kneexo_protocol::{Decoder, Feed, frame};

use crate::live::{LiveItem, LiveTap};
use crate::serve::pace::{LoopStats, Pacer};
use crate::targets::line::{Impairments, LinkStats};
use crate::targets::sim::{Exo, ExoError, Rig, VirtualExo};

/// The last part of each control period the loop spins by default, µs: on this 2-core VM a
/// sleep often wakes hundreds of µs late (over 60 s a 200 µs spin gave p99 lateness 5.3 ms,
/// 800 µs gave 1 µs in a quiet minute and 1.3–2.2 ms in busy ones; harness/SERVE.md), at the
/// cost of 80 % of a core.
pub const DEFAULT_SPIN_US: u64 = 800;

/// How often the line is carried on between two ticks: bytes reach the client, and the
/// client's bytes the line, at most this late, as a UART's would not wait for a tick.
const IO_STEP: Duration = Duration::from_micros(250);

/// Output for a client that does not read is kept up to this many bytes, then discarded.
const MAX_PENDING_OUT: usize = 64 * 1024;

/// Errors of the server.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The pseudo-terminal could not be created or polled.
    #[error("pseudo-terminal: {0}")]
    Pty(#[from] nix::Error),
    /// A non-loopback address without [`ServeOptions::allow_remote`].
    #[error(
        "{addr} is not a loopback address: the served exo takes commands from whoever          connects; allow remote clients explicitly (--allow-remote) to listen there"
    )]
    NotLoopback {
        /// The address.
        addr: SocketAddr,
    },
    /// The TCP port could not be opened.
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// An endpoint failed.
    #[error("{endpoint}: {source}")]
    Io {
        /// The endpoint.
        endpoint: String,
        /// Why.
        source: std::io::Error,
    },
    /// The plant could not be built or stepped.
    #[error("simulator: {0}")]
    Plant(#[from] PlantError),
    /// The device under test could not run.
    #[error(transparent)]
    Exo(#[from] ExoError),
}

/// Where an endpoint listens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Listen {
    /// A new pseudo-terminal pair; clients open its slave side.
    Pty,
    /// A TCP port; one client at a time, a new one takes over from the old (whose
    /// connection is shut down).
    Tcp(SocketAddr),
}

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The plant.
    pub params: Params,
    /// The plant's seed.
    pub seed: u64,
    /// The device link.
    pub device: Listen,
    /// The simulator's control channel.
    pub control: Listen,
    /// What the device link does to the bytes, both ways, until a client's
    /// `SimCommand::SetLink` changes it.
    pub impairments: Impairments,
    /// Seed of the link's damage.
    pub link_seed: u64,
    /// The last part of each period the pacer spins instead of sleeping.
    pub spin: Duration,
    /// Loop statistics are logged this often (`None`: only at the end).
    pub report_every: Option<Duration>,
    /// Run the loop's thread under the real-time FIFO scheduler (needs the privilege; the
    /// loop runs on with a warning without it).
    pub realtime: bool,
    /// Whether a TCP endpoint may listen on an address other than loopback.
    pub allow_remote: bool,
}

/// One endpoint: a pseudo-terminal's master side or a TCP listener with its client.
struct Endpoint {
    kind: Port,
    out: Vec<u8>,
    connected: bool,
    discarded: u64,
    /// TCP clients that took over from a connected one.
    takeovers: u64,
}

enum Port {
    Pty {
        master: File,
        path: PathBuf,
    },
    Tcp {
        listener: TcpListener,
        addr: SocketAddr,
        client: Option<TcpStream>,
    },
}

impl Endpoint {
    fn open(listen: Listen, allow_remote: bool) -> Result<Endpoint, ServeError> {
        if let Listen::Tcp(addr) = listen
            && !addr.ip().is_loopback()
            && !allow_remote
        {
            return Err(ServeError::NotLoopback { addr });
        }
        let kind = match listen {
            Listen::Pty => {
                let pair = nix::pty::openpty(None, None)?;
                let mut termios = nix::sys::termios::tcgetattr(pair.slave.as_fd())?;
                nix::sys::termios::cfmakeraw(&mut termios);
                nix::sys::termios::tcsetattr(
                    pair.slave.as_fd(),
                    nix::sys::termios::SetArg::TCSANOW,
                    &termios,
                )?;
                let path = nix::unistd::ttyname(pair.slave.as_fd())?;
                nix::fcntl::fcntl(
                    pair.master.as_fd(),
                    nix::fcntl::FcntlArg::F_SETFL(nix::fcntl::OFlag::O_NONBLOCK),
                )?;
                // The slave closes here: a client opens it by path, and the master sees a
                // hang-up while none has it open.
                Port::Pty {
                    master: File::from(pair.master),
                    path,
                }
            }
            Listen::Tcp(addr) => {
                let listener = TcpListener::bind(addr)
                    .map_err(|source| ServeError::Listen { addr, source })?;
                let addr = listener
                    .local_addr()
                    .map_err(|source| ServeError::Listen { addr, source })?;
                listener
                    .set_nonblocking(true)
                    .map_err(|source| ServeError::Listen { addr, source })?;
                Port::Tcp {
                    listener,
                    addr,
                    client: None,
                }
            }
        };
        Ok(Endpoint {
            kind,
            out: Vec::new(),
            connected: false,
            discarded: 0,
            takeovers: 0,
        })
    }

    /// The `--target` / `--sim-control` string a harness uses to reach this endpoint.
    fn target(&self) -> String {
        match &self.kind {
            Port::Pty { path, .. } => format!("serial:{}", path.display()),
            Port::Tcp { addr, .. } => format!("tcp:{addr}"),
        }
    }

    fn io(&self, source: std::io::Error) -> ServeError {
        ServeError::Io {
            endpoint: self.target(),
            source,
        }
    }

    /// Looks for a client arriving or leaving; returns `Some(connected)` on a change.
    fn poll_client(&mut self) -> Result<Option<bool>, ServeError> {
        let now = match &mut self.kind {
            Port::Pty { master, .. } => {
                let mut fds = [nix::poll::PollFd::new(
                    master.as_fd(),
                    nix::poll::PollFlags::empty(),
                )];
                nix::poll::poll(&mut fds, nix::poll::PollTimeout::ZERO)?;
                let hup = fds[0]
                    .revents()
                    .is_some_and(|r| r.contains(nix::poll::PollFlags::POLLHUP));
                !hup
            }
            Port::Tcp {
                listener, client, ..
            } => {
                match listener.accept() {
                    Ok((stream, peer)) => {
                        let configured = stream
                            .set_nonblocking(true)
                            .and_then(|()| stream.set_nodelay(true));
                        match configured {
                            Ok(()) => {
                                if let Some(old) = client.replace(stream) {
                                    let old_peer = old
                                        .peer_addr()
                                        .map_or_else(|_| "?".to_string(), |a| a.to_string());
                                    tracing::warn!(
                                        new = %peer,
                                        old = %old_peer,
                                        "a new client takes the link over; the old one's \
                                         connection is shut down and the new one must say hello"
                                    );
                                    // The old client reads end-of-file: its session is over.
                                    let _ = old.shutdown(std::net::Shutdown::Both);
                                    self.out.clear();
                                    self.connected = false;
                                    self.takeovers += 1;
                                }
                            }
                            Err(e) => tracing::warn!(%peer, "client refused: {e}"),
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                    Err(e) => return Err(self.io(e)),
                }
                client.is_some()
            }
        };
        if now == self.connected {
            return Ok(None);
        }
        self.connected = now;
        if !now {
            self.out.clear();
        }
        Ok(Some(now))
    }

    /// Appends what the client sent to `into`.
    fn read(&mut self, into: &mut Vec<u8>) -> Result<(), ServeError> {
        if !self.connected {
            return Ok(());
        }
        let mut buf = [0u8; 1024];
        loop {
            let got = match &mut self.kind {
                Port::Pty { master, .. } => master.read(&mut buf),
                Port::Tcp { client, .. } => match client {
                    Some(c) => c.read(&mut buf),
                    None => return Ok(()),
                },
            };
            match got {
                Ok(0) => {
                    self.hang_up();
                    return Ok(());
                }
                Ok(n) => into.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if is_hang_up(&e) => {
                    self.hang_up();
                    return Ok(());
                }
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    /// Sends bytes to the client; without one they are discarded.
    fn write(&mut self, bytes: &[u8]) -> Result<(), ServeError> {
        if !self.connected {
            self.discarded += bytes.len() as u64;
            return Ok(());
        }
        let room = MAX_PENDING_OUT.saturating_sub(self.out.len());
        let keep = bytes.len().min(room);
        self.out.extend_from_slice(&bytes[..keep]);
        self.discarded += (bytes.len() - keep) as u64;
        while !self.out.is_empty() {
            let sent = match &mut self.kind {
                Port::Pty { master, .. } => master.write(&self.out),
                Port::Tcp { client, .. } => match client {
                    Some(c) => c.write(&self.out),
                    None => return Ok(()),
                },
            };
            match sent {
                Ok(0) => break,
                Ok(n) => {
                    self.out.drain(..n);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if is_hang_up(&e) => {
                    self.hang_up();
                    break;
                }
                Err(e) => return Err(self.io(e)),
            }
        }
        Ok(())
    }

    /// The client left (end-of-file or a broken connection): the link is unconnected from
    /// now on, so that the next client to arrive, even within the same period, is a new
    /// connection that must say hello.
    fn hang_up(&mut self) {
        if let Port::Tcp { client, .. } = &mut self.kind {
            *client = None;
            self.connected = false;
            self.out.clear();
            tracing::info!("device-link client left");
        }
    }
}

/// Puts the calling thread under `SCHED_FIFO` at the middle of its priority range.
pub fn make_realtime() -> Result<(), thread_priority::Error> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let priority = ThreadPriorityValue::try_from(50u8)
        .map_err(|_| thread_priority::Error::Priority("50 is out of range"))?;
    thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        ThreadPriority::Crossplatform(priority),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
}

/// EIO on a pty master whose slave closed; a reset or broken TCP connection.
fn is_hang_up(e: &std::io::Error) -> bool {
    e.raw_os_error() == Some(nix::libc::EIO)
        || matches!(
            e.kind(),
            ErrorKind::ConnectionReset | ErrorKind::ConnectionAborted | ErrorKind::BrokenPipe
        )
}

/// Stops a running server, or cuts its device link, from another thread.
#[derive(Debug, Clone, Default)]
pub struct ServeHandle {
    stop: Arc<AtomicBool>,
    link_cut: Arc<AtomicBool>,
}

impl ServeHandle {
    /// Asks the server to stop after the current period.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Cuts the device link both ways (`true`) or restores it (`false`).
    pub fn cut_link(&self, cut: bool) {
        self.link_cut.store(cut, Ordering::SeqCst);
    }
}

/// What a server did, reported when it stops.
#[derive(Debug, Clone, Copy, Default)]
pub struct ServeReport {
    /// The real-time loop.
    pub loop_stats: LoopStats,
    /// Host → device pipe, since the last reset of the virtual exo.
    pub to_device: LinkStats,
    /// Device → host pipe, since the last reset of the virtual exo.
    pub to_host: LinkStats,
    /// Device bytes discarded for want of a reading client.
    pub discarded: u64,
    /// Device-link clients that connected.
    pub clients: u64,
    /// Of those, TCP clients that took the link over from a connected one.
    pub takeovers: u64,
    /// Periods whose end found host bytes unread at the device (the host sent faster than
    /// the device's 64 bytes a tick), since the last reset of the virtual exo.
    pub input_waited_ticks: u32,
    /// Control requests answered.
    pub control_requests: u64,
    /// Control frames that did not decode.
    pub control_rejected: u64,
}

impl std::fmt::Display for ServeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let link = |s: &LinkStats| {
            format!(
                "{} bytes in, {} out, {} bits flipped, {} dropped, {} duplicated, {} cut",
                s.bytes_in, s.bytes_out, s.flipped_bits, s.dropped, s.duplicated, s.cut
            )
        };
        writeln!(f, "loop: {}", self.loop_stats)?;
        writeln!(f, "host → device: {}", link(&self.to_device))?;
        writeln!(f, "device → host: {}", link(&self.to_host))?;
        writeln!(
            f,
            "{} clients ({} took over), {} device bytes discarded without a client, {} control requests, {} control frames rejected",
            self.clients,
            self.takeovers,
            self.discarded,
            self.control_requests,
            self.control_rejected
        )?;
        write!(
            f,
            "{} periods ended with host bytes unread at the device (input above 64 bytes a period)",
            self.input_waited_ticks
        )
    }
}

/// A bound server, ready to run: the virtual exo by default, or any other device under
/// test with its plant ([`Server::with_exo`], e.g. the emulated board).
pub struct Server<E: Exo = VirtualExo> {
    rig: Rig<E>,
    device: Endpoint,
    control: Endpoint,
    control_decoder: Decoder<SimRequest>,
    scratch: Vec<u8>,
    handle: ServeHandle,
    spin: Duration,
    report_every: Option<Duration>,
    realtime: bool,
    report: ServeReport,
    live: Option<(LiveTap, std::time::Instant)>,
}

impl Server {
    /// Builds the virtual exo with the options' plant and opens both endpoints.
    pub fn bind(options: &ServeOptions) -> Result<Server, ServeError> {
        let exo = VirtualExo::new(options.params.clone(), options.seed)?;
        Server::with_exo(exo, options)
    }
}

impl<E: Exo> Server<E> {
    /// Serves `exo` (just booted, its plant built from the options' or its own) and opens
    /// both endpoints.
    pub fn with_exo(exo: E, options: &ServeOptions) -> Result<Server<E>, ServeError> {
        let rig = Rig::with_exo(exo, options.impairments.to_setup(options.link_seed));
        Ok(Server {
            rig,
            device: Endpoint::open(options.device, options.allow_remote)?,
            control: Endpoint::open(options.control, options.allow_remote)?,
            control_decoder: Decoder::new(),
            scratch: Vec::new(),
            handle: ServeHandle::default(),
            spin: options.spin,
            report_every: options.report_every,
            realtime: options.realtime,
            report: ServeReport::default(),
            live: None,
        })
    }

    /// Hands a copy of every byte the client receives to a live view, with the time since
    /// this call.
    pub fn set_live(&mut self, tap: LiveTap) {
        self.live = Some((tap, std::time::Instant::now()));
    }

    fn to_live(&self, bytes: &[u8]) {
        if let Some((tap, since)) = &self.live {
            tap.send(LiveItem::Bytes {
                t_s: since.elapsed().as_secs_f64(),
                bytes: bytes.to_vec(),
            });
        }
    }

    /// The `--target` of the device link, e.g. `serial:/dev/pts/3` or `tcp:127.0.0.1:7070`.
    pub fn device_target(&self) -> String {
        self.device.target()
    }

    /// The `--sim-control` of the simulator's control channel.
    pub fn control_target(&self) -> String {
        self.control.target()
    }

    /// A handle to stop the server or cut its link from another thread.
    pub fn handle(&self) -> ServeHandle {
        self.handle.clone()
    }

    /// Runs paced to wall-clock time until [`ServeHandle::stop`].
    pub fn run(mut self) -> Result<ServeReport, ServeError> {
        // Sleeps end when asked, not up to the default 50 µs later.
        #[cfg(target_os = "linux")]
        if let Err(e) = nix::sys::prctl::set_timerslack(1) {
            tracing::warn!("timer slack stays at its default: {e}");
        }
        if self.realtime {
            match make_realtime() {
                Ok(()) => tracing::info!("real-time FIFO scheduling"),
                Err(e) => tracing::warn!("no real-time scheduling ({e}); running on the default"),
            }
        }
        let period = Duration::from_micros(u64::from(CONTROL_PERIOD_US));
        let mut pacer = Pacer::new(period, self.spin);
        let mut next_report_s = self.report_every.map(|d| d.as_secs_f64());
        tracing::info!(
            device = %self.device_target(),
            control = %self.control_target(),
            "serving the virtual exo"
        );
        while !self.handle.stop.load(Ordering::SeqCst) {
            let now_s =
                pacer.wait_serving(IO_STEP, |into_period_s| self.serve_line(into_period_s))?;
            // The device's step runs as late as its period started: that is the served
            // exo's step time on the wall clock (its own execution is about a µs).
            self.rig.step_time(pacer.last_late_us());
            self.period()?;
            if let (Some(due), Some(every)) = (next_report_s, self.report_every)
                && now_s >= due
            {
                next_report_s = Some(due + every.as_secs_f64());
                let window = pacer.take_window();
                tracing::info!(
                    periods = window.periods,
                    p50_us = window.p50_us,
                    p99_us = window.p99_us,
                    max_us = window.max_us,
                    missed = window.missed,
                    "real-time loop"
                );
            }
        }
        self.report.loop_stats = pacer.stats();
        (self.report.to_device, self.report.to_host) = self.rig.line().stats();
        self.report.discarded = self.device.discarded;
        self.report.takeovers = self.device.takeovers;
        self.report.input_waited_ticks = self.rig.input_waited_ticks();
        tracing::info!(loop_stats = %self.report.loop_stats, "stopped");
        Ok(self.report)
    }

    /// Between ticks: the client's bytes onto the line, the line carried on, what reached
    /// the client written to it.
    fn serve_line(&mut self, into_period_s: f64) -> Result<(), ServeError> {
        self.scratch.clear();
        self.device.read(&mut self.scratch)?;
        self.rig.host_wrote(&self.scratch);
        self.scratch.clear();
        self.rig.carry(into_period_s, &mut self.scratch);
        if !self.scratch.is_empty() {
            self.device.write(&self.scratch)?;
            self.to_live(&self.scratch);
        }
        Ok(())
    }

    /// One control period: the client's bytes, the control channel, the rig's period.
    fn period(&mut self) -> Result<(), ServeError> {
        let cut = self.handle.link_cut.load(Ordering::SeqCst);
        self.rig.line_mut().cut_by_hand(cut);

        if let Some(connected) = self.device.poll_client()? {
            if connected {
                self.report.clients += 1;
                // A new client starts unconnected: it must say hello first.
                self.rig.end_session();
            }
            tracing::info!(connected, endpoint = %self.device_target(), "device link");
            self.rig.line_mut().forget_host_bytes();
        }
        self.scratch.clear();
        self.device.read(&mut self.scratch)?;
        self.rig.host_wrote(&self.scratch);

        self.control_channel()?;

        self.scratch.clear();
        self.rig.period(&mut self.scratch)?;
        if !self.scratch.is_empty() {
            self.device.write(&self.scratch)?;
            self.to_live(&self.scratch);
        }
        Ok(())
    }

    fn control_channel(&mut self) -> Result<(), ServeError> {
        if let Some(connected) = self.control.poll_client()? {
            tracing::info!(connected, endpoint = %self.control_target(), "control channel");
            self.control_decoder = Decoder::new();
        }
        let mut bytes = Vec::new();
        self.control.read(&mut bytes)?;
        let mut input = bytes.as_slice();
        let mut replies = Vec::new();
        loop {
            match self.control_decoder.feed(input) {
                Feed::Consumed => break,
                Feed::Error { error, rest } => {
                    self.report.control_rejected += 1;
                    tracing::warn!("control channel: frame rejected: {error}");
                    input = rest;
                }
                Feed::Message { message, rest } => {
                    let reply: SimReply = self.rig.simulate(message);
                    if matches!(message.command, SimCommand::Reset(_)) {
                        tracing::info!("the virtual exo was power-cycled");
                    }
                    self.report.control_requests += 1;
                    tracing::debug!(?message, ?reply, "control request");
                    let wire = frame::Frame::new(&reply).expect("simulator replies fit a frame");
                    replies.extend_from_slice(wire.as_bytes());
                    input = rest;
                }
            }
        }
        if !replies.is_empty() {
            self.control.write(&replies)?;
        }
        Ok(())
    }
}
