//! Benchmarks of the served virtual exo over a real pseudo-terminal (harness/SERVE.md):
//!
//! - `latency [N]`: N valve commands in bench mode; for each, the time from sending it to
//!   its acknowledgement (the firmware drives the valve in the tick that acknowledges) and
//!   to the first telemetry frame showing it.
//! - `throughput [SECONDS]`: the telemetry stream against the baud rate: bytes per second
//!   received against the line's capacity, frames lost (sequence gaps), rejected, and
//!   dropped by the device for want of room; then at 115 200 baud with pings answered on top
//!   of the telemetry, to fill the line.
//!
//! `KNEEXO_REALTIME=1` serves under `SCHED_FIFO`. The loop's period jitter is measured by `kneexo sim serve` itself (its report at Ctrl-C).
//! Run with `--release`: `cargo run --release -p kneexo-harness --example serve_bench -- latency`.

use std::cell::Cell;
use std::rc::Rc;
use std::time::{Duration, Instant};

use kneexo_harness::link::{BITS_PER_BYTE, Impairments};
use kneexo_harness::serve::{Listen, ServeHandle, ServeOptions, ServeReport, Server};
use kneexo_harness::session::{Interrupt, Session};
use kneexo_harness::trace::{self, Header, TraceWriter};
use kneexo_harness::transport::{
    SerialTransport, SimulatorChannel, TargetSpec, Transport, TransportError,
};
use kneexo_plant_sim::Params;
use kneexo_plant_sim::rng::Rng;
use kneexo_protocol::{
    Actuators, Command, Decoder, DeviceMessage, DeviceToHost, Feed, HostToDevice, Mode, frame,
};

/// A transport whose clock the benchmark shares, so that send times and arrival times are
/// on one clock.
struct SharedClock {
    inner: SerialTransport,
    start: Instant,
    bytes: Rc<Cell<u64>>,
}

impl Transport for SharedClock {
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.inner.send(bytes)
    }
    fn wait(&mut self, until_s: f64, rx: &mut Vec<u8>) -> Result<(), TransportError> {
        let left = (until_s - self.now_s()).max(0.0);
        let before = rx.len();
        let r = self.inner.wait(self.inner.now_s() + left, rx);
        self.bytes
            .set(self.bytes.get() + (rx.len() - before) as u64);
        r
    }
    fn simulator(&mut self) -> Option<&mut dyn SimulatorChannel> {
        None
    }
}

fn serve(baud: u32) -> (ServeHandle, std::thread::JoinHandle<ServeReport>, String) {
    let server = Server::bind(&ServeOptions {
        params: Params::default(),
        seed: 1,
        device: Listen::Pty,
        control: Listen::Pty,
        impairments: Impairments {
            baud: Some(baud),
            ..Impairments::default()
        },
        link_seed: 1,
        spin: Duration::from_micros(200),
        report_every: None,
        realtime: std::env::var_os("KNEEXO_REALTIME").is_some(),
    })
    .expect("server");
    let device = server.device_target();
    let handle = server.handle();
    let thread = std::thread::spawn(move || server.run().expect("server run"));
    (handle, thread, device)
}

fn connect(device: &str, baud: u32) -> (SharedClock, TraceWriter) {
    let TargetSpec::Serial { path, .. } = TargetSpec::parse(device).expect("target") else {
        unreachable!("the server serves a pty");
    };
    let header = Header {
        format: trace::FORMAT.into(),
        format_version: trace::FORMAT_VERSION,
        scenario: "serve-bench".into(),
        scenario_file: String::new(),
        scenario_source: String::new(),
        target: device.into(),
        seed: 0,
        harness_version: env!("CARGO_PKG_VERSION").into(),
        protocol_version: kneexo_protocol::PROTOCOL_VERSION,
        schema_id: kneexo_protocol::SCHEMA_ID,
        started_unix_s: None,
    };
    let trace_path = std::env::temp_dir().join(format!("kneexo-serve-bench-{baud}.jsonl"));
    let transport = SharedClock {
        inner: SerialTransport::open(&path, baud).expect("open the pty"),
        start: Instant::now(),
        bytes: Rc::new(Cell::new(0)),
    };
    (
        transport,
        TraceWriter::create(&trace_path, header).expect("trace"),
    )
}

fn percentiles(mut v: Vec<f64>) -> String {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1] * 1e3;
    format!(
        "p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (n = {})",
        at(0.5),
        at(0.99),
        at(1.0),
        v.len()
    )
}

fn frame_len(command: Command) -> usize {
    let mut wire = [0u8; frame::MAX_FRAME_LEN];
    frame::encode(
        &HostToDevice {
            request_id: 1000,
            command,
        },
        &mut wire,
    )
    .expect("fits")
}

/// A bare client for the latency figures: every device message stamped as it arrives,
/// without the session's 5 ms polling of answers.
struct Raw {
    link: SharedClock,
    decoder: Decoder<DeviceToHost>,
    rx: Vec<u8>,
    next_id: u16,
}

impl Raw {
    fn send(&mut self, command: Command) -> u16 {
        let request_id = self.next_id;
        self.next_id += 1;
        let mut wire = [0u8; frame::MAX_FRAME_LEN];
        let n = frame::encode(
            &HostToDevice {
                request_id,
                command,
            },
            &mut wire,
        )
        .expect("fits");
        self.link.send(&wire[..n]).expect("send");
        request_id
    }

    /// Reads until `until_s`, or until `done` says so of a message; returns its arrival.
    fn read_until(
        &mut self,
        until_s: f64,
        mut done: impl FnMut(&DeviceMessage) -> bool,
    ) -> Option<f64> {
        while self.link.now_s() < until_s {
            self.rx.clear();
            let mut rx = std::mem::take(&mut self.rx);
            self.link.wait(until_s, &mut rx).expect("read");
            let t = self.link.now_s();
            let mut input = rx.as_slice();
            let mut hit = false;
            loop {
                match self.decoder.feed(input) {
                    Feed::Consumed => break,
                    Feed::Error { rest, .. } => input = rest,
                    Feed::Message { message, rest } => {
                        hit |= done(&message.message);
                        input = rest;
                    }
                }
            }
            self.rx = rx;
            if hit {
                return Some(t);
            }
        }
        None
    }

    fn request(&mut self, command: Command) -> (DeviceMessage, f64) {
        let id = self.send(command);
        let mut answer = None;
        let t = self
            .read_until(self.link.now_s() + 1.0, |m| match *m {
                DeviceMessage::Ack { request_id }
                | DeviceMessage::Nack { request_id, .. }
                | DeviceMessage::Pong { request_id, .. }
                    if request_id == id =>
                {
                    answer = Some(*m);
                    true
                }
                DeviceMessage::HelloReply(h) if h.request_id == id => {
                    answer = Some(*m);
                    true
                }
                _ => false,
            })
            .expect("an answer within 1 s");
        (answer.expect("answered"), t)
    }
}

fn latency(n: usize) {
    let baud = 115_200;
    let (handle, thread, device) = serve(baud);
    let (link, _trace) = connect(&device, baud);
    let mut raw = Raw {
        link,
        decoder: Decoder::new(),
        rx: Vec::new(),
        next_id: 1,
    };
    let local = kneexo_protocol::handshake::Identity::LOCAL;
    raw.request(Command::Hello {
        protocol_version: local.protocol_version,
        schema_id: local.schema_id,
    });
    for c in [Command::Disarm, Command::SetMode(Mode::Bench), Command::Arm] {
        let (answer, _) = raw.request(c);
        assert!(
            matches!(answer, DeviceMessage::Ack { .. }),
            "{c:?}: {answer:?}"
        );
    }
    let mut rng = Rng::new(7);
    let words = [0b0000_0101u8, 0b0000_1010];
    let (mut ack, mut seen) = (Vec::new(), Vec::new());
    for i in 0..n {
        let word = Actuators::from_bits(words[i % 2]).expect("valves");
        // Send at a random phase of the 10 ms telemetry period; the heartbeat feeds the
        // watchdog.
        raw.send(Command::Heartbeat);
        let idle = raw.link.now_s() + 0.002 + 0.01 * rng.uniform();
        raw.read_until(idle, |_| false);
        let t_sent = raw.link.now_s();
        let (answer, t_ack) = raw.request(Command::Bench { actuators: word });
        assert!(matches!(answer, DeviceMessage::Ack { .. }), "{answer:?}");
        ack.push(t_ack - t_sent);
        let t_seen = raw
            .read_until(
                t_sent + 1.0,
                |m| matches!(m, DeviceMessage::Telemetry(t) if t.actuators == word),
            )
            .expect("telemetry within 1 s");
        seen.push(t_seen - t_sent);
    }
    raw.request(Command::Disarm);
    raw.request(Command::SetMode(Mode::Unassisted));
    handle.stop();
    let report = thread.join().expect("server");
    let byte_s = f64::from(BITS_PER_BYTE) / f64::from(baud);
    let wire = |c: Command| frame_len(c) as f64 * byte_s * 1e3;
    let cmd = wire(Command::Bench {
        actuators: Actuators::SAFE,
    });
    println!("command-to-effect at {baud} baud over a pty ({n} valve commands, bench mode):");
    println!(
        "  command → its ack (the valve is driven in the tick that acks): {}",
        percentiles(ack)
    );
    println!(
        "  command → first telemetry showing it (10 ms period):          {}",
        percentiles(seen)
    );
    println!(
        "  bench command {cmd:.2} ms on the wire; goal for the effect: 2 periods + wire = {:.2} ms",
        2.0 + cmd
    );
    println!("  server loop: {}", report.loop_stats);
}

/// One row of the throughput table: the device's stream at `baud`, with `pings_per_s`
/// pings answered on top of the telemetry, measured over `seconds`.
fn measure(baud: u32, pings_per_s: u32, seconds: f64) {
    let (handle, thread, device) = serve(baud);
    let (mut transport, mut trace) = connect(&device, baud);
    let clock = transport.start;
    let now = move || clock.elapsed().as_secs_f64();
    let counter = transport.bytes.clone();
    let (lost, rejected, dropped, received, elapsed);
    {
        let mut s = Session::new(&mut transport, &mut trace, Interrupt::new());
        s.handshake().expect("hello");
        let per_slot = pings_per_s / 100;
        let mut nonce = 0u32;
        let mut window = |s: &mut Session<'_>, until: f64| {
            while now() < until {
                s.send(Command::Heartbeat).expect("heartbeat");
                for _ in 0..per_slot {
                    nonce += 1;
                    s.send(Command::Ping { nonce }).expect("ping");
                }
                s.pump(now() + 0.01).expect("pump");
            }
        };
        // Let the stream settle, then count.
        window(&mut s, now() + 0.5);
        let before = s.recording.clone();
        let bytes_before = counter.get();
        let t_start = now();
        window(&mut s, t_start + seconds);
        lost = s.recording.lost_frames - before.lost_frames;
        rejected = s.recording.rejected_frames - before.rejected_frames;
        let link = |r: &kneexo_harness::session::Recording| {
            r.telemetry.last().map_or(0, |t| t.value.link.tx_dropped)
        };
        dropped = link(&s.recording) - link(&before);
        received = (counter.get() - bytes_before) as f64;
        elapsed = now() - t_start;
    }
    handle.stop();
    thread.join().expect("server");
    let capacity = f64::from(baud) / f64::from(BITS_PER_BYTE);
    let rate = received / elapsed;
    println!(
        "  {baud:>6}  {pings_per_s:>7}   {capacity:>12.0}   {rate:>12.0}   {:>4.0} %  {lost:>5}  {rejected:>8}  {dropped:>17}",
        100.0 * rate / capacity
    );
}

fn throughput(seconds: f64) {
    println!(
        "device → host stream: telemetry every 10 ms (the firmware's minimum) plus pongs, {seconds} s each:"
    );
    println!(
        "    baud  pings/s   capacity B/s   received B/s   share   lost  rejected  device tx_dropped"
    );
    for baud in [115_200u32, 57_600, 38_400, 28_800, 19_200, 9_600] {
        measure(baud, 0, seconds);
    }
    for pings in [400, 600, 700, 800, 1000] {
        measure(115_200, pings, seconds);
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("latency") => latency(args.get(1).and_then(|a| a.parse().ok()).unwrap_or(200)),
        Some("throughput") => throughput(args.get(1).and_then(|a| a.parse().ok()).unwrap_or(5.0)),
        _ => eprintln!("usage: serve_bench latency [N] | throughput [SECONDS]"),
    }
}
