//! Reaching a served virtual exo (`kneexo sim serve`) from the harness: [`TcpTransport`], the
//! device link over TCP, and [`RemoteSimulator`], the simulator's control channel over a
//! second serial port or TCP port, attached to any transport by [`WithSimulator`] so that the
//! session's cues and fault injections reach the served plant.

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use kneexo_protocol::sim::{SimCommand, SimReply, SimRequest};
use kneexo_protocol::{Decoder, Feed, frame};

use crate::targets::transport::{SimulatorChannel, TargetSpec, Transport, TransportError};

/// How long the harness waits for a simulator reply, s. The control channel is not impaired,
/// so a request is not repeated.
pub const SIM_REPLY_TIMEOUT_S: f64 = 2.0;

/// How long one read blocks before the caller checks its deadline.
const READ_POLL: Duration = Duration::from_millis(2);

/// A byte stream the harness can read with a short timeout.
trait Stream: Read + Write + Send {}
impl<T: Read + Write + Send> Stream for T {}

fn connect_tcp(addr: &str) -> Result<TcpStream, TransportError> {
    let io = |source| TransportError::Io {
        target: format!("tcp:{addr}"),
        source,
    };
    let stream = TcpStream::connect(addr).map_err(io)?;
    stream.set_nodelay(true).map_err(io)?;
    stream.set_read_timeout(Some(READ_POLL)).map_err(io)?;
    Ok(stream)
}

fn open_stream(spec: &TargetSpec) -> Result<Box<dyn Stream>, TransportError> {
    match spec {
        TargetSpec::Tcp { addr } => Ok(Box::new(connect_tcp(addr)?)),
        TargetSpec::Serial { path, baud } => {
            let port = serialport::new(path, *baud)
                .timeout(READ_POLL)
                .open()
                .map_err(|source| TransportError::Open {
                    path: path.clone(),
                    source,
                })?;
            Ok(Box::new(port))
        }
        TargetSpec::Sim | TargetSpec::Avr { .. } => Err(TransportError::UnknownTarget(
            "sim (the simulator's control channel is `serial:PATH` or `tcp:ADDR:PORT`)".into(),
        )),
    }
}

/// Reads once into `rx`; `Ok(false)` when nothing came within the poll interval.
fn read_some(
    stream: &mut dyn Stream,
    buf: &mut [u8],
    rx: &mut Vec<u8>,
    name: &str,
) -> Result<bool, TransportError> {
    match stream.read(buf) {
        Ok(0) => Err(TransportError::Io {
            target: name.to_string(),
            source: std::io::Error::new(ErrorKind::UnexpectedEof, "the device closed the link"),
        }),
        Ok(n) => {
            rx.extend_from_slice(&buf[..n]);
            Ok(true)
        }
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
            ) =>
        {
            Ok(false)
        }
        Err(source) => Err(TransportError::Io {
            target: name.to_string(),
            source,
        }),
    }
}

/// The device link over TCP (a served virtual exo, or a serial-to-TCP bridge).
pub struct TcpTransport {
    name: String,
    stream: TcpStream,
    opened: Instant,
    buf: Vec<u8>,
}

impl TcpTransport {
    /// Connects to `addr` (`HOST:PORT`).
    pub fn connect(addr: &str) -> Result<TcpTransport, TransportError> {
        Ok(TcpTransport {
            name: format!("tcp:{addr}"),
            stream: connect_tcp(addr)?,
            opened: Instant::now(),
            buf: vec![0; 4096],
        })
    }
}

impl Transport for TcpTransport {
    fn describe(&self) -> String {
        self.name.clone()
    }

    fn now_s(&self) -> f64 {
        self.opened.elapsed().as_secs_f64()
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.stream
            .write_all(bytes)
            .map_err(|source| TransportError::Io {
                target: self.name.clone(),
                source,
            })
    }

    fn wait(&mut self, until_s: f64, rx: &mut Vec<u8>) -> Result<(), TransportError> {
        loop {
            if read_some(&mut self.stream, &mut self.buf, rx, &self.name)? {
                return Ok(());
            }
            if self.now_s() >= until_s {
                return Ok(());
            }
        }
    }

    fn simulator(&mut self) -> Option<&mut dyn SimulatorChannel> {
        None
    }
}

/// The simulator's control channel of a served virtual exo.
pub struct RemoteSimulator {
    name: String,
    stream: Box<dyn Stream>,
    decoder: Decoder<SimReply>,
    next_id: u16,
    buf: Vec<u8>,
}

impl RemoteSimulator {
    /// Opens the channel at `spec` (`serial:PATH` or `tcp:ADDR:PORT`).
    pub fn open(spec: &TargetSpec) -> Result<RemoteSimulator, TransportError> {
        let name = match spec {
            TargetSpec::Tcp { addr } => format!("tcp:{addr}"),
            TargetSpec::Serial { path, .. } => format!("serial:{path}"),
            TargetSpec::Sim => "sim".into(),
            TargetSpec::Avr { .. } => "avr".into(),
        };
        Ok(RemoteSimulator {
            stream: open_stream(spec)?,
            name,
            decoder: Decoder::new(),
            next_id: 1,
            buf: vec![0; 1024],
        })
    }

    /// The channel as the user named it.
    pub fn describe(&self) -> &str {
        &self.name
    }
}

impl SimulatorChannel for RemoteSimulator {
    fn request(&mut self, command: SimCommand) -> Result<SimReply, TransportError> {
        let request_id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        let wire = frame::Frame::new(&SimRequest {
            request_id,
            command,
        })
        .map_err(|e| TransportError::Simulator(e.to_string()))?;
        self.stream
            .write_all(wire.as_bytes())
            .and_then(|()| self.stream.flush())
            .map_err(|source| TransportError::Io {
                target: self.name.clone(),
                source,
            })?;
        let deadline = Instant::now() + Duration::from_secs_f64(SIM_REPLY_TIMEOUT_S);
        let mut rx = Vec::new();
        loop {
            rx.clear();
            read_some(self.stream.as_mut(), &mut self.buf, &mut rx, &self.name)?;
            let mut input = rx.as_slice();
            loop {
                match self.decoder.feed(input) {
                    Feed::Consumed => break,
                    Feed::Error { error, rest } => {
                        tracing::warn!(channel = %self.name, "simulator reply rejected: {error}");
                        input = rest;
                    }
                    Feed::Message { message, rest } => {
                        if message.request_id() == request_id {
                            return Ok(message);
                        }
                        input = rest;
                    }
                }
            }
            if Instant::now() >= deadline {
                return Err(TransportError::Simulator(format!(
                    "{}: no reply to {command:?} within {SIM_REPLY_TIMEOUT_S} s",
                    self.name
                )));
            }
        }
    }
}

/// A transport with a simulator's control channel attached: a served virtual exo reached
/// over its device link and its control channel.
pub struct WithSimulator {
    inner: Box<dyn Transport>,
    sim: RemoteSimulator,
}

impl WithSimulator {
    /// `inner`, with `sim` as its simulator.
    pub fn new(inner: Box<dyn Transport>, sim: RemoteSimulator) -> WithSimulator {
        WithSimulator { inner, sim }
    }
}

impl Transport for WithSimulator {
    fn describe(&self) -> String {
        format!(
            "{} (sim control {})",
            self.inner.describe(),
            self.sim.describe()
        )
    }

    fn now_s(&self) -> f64 {
        self.inner.now_s()
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.inner.send(bytes)
    }

    fn wait(&mut self, until_s: f64, rx: &mut Vec<u8>) -> Result<(), TransportError> {
        self.inner.wait(until_s, rx)
    }

    fn simulator(&mut self) -> Option<&mut dyn SimulatorChannel> {
        Some(&mut self.sim)
    }

    fn discard_stale_input(&mut self) -> Result<usize, TransportError> {
        self.inner.discard_stale_input()
    }
}
