//! A soak of the served virtual exo: the server of `kneexo sim serve --tcp` in this process,
//! its device link damaged both ways (bit flips, lost and doubled bytes at the given rates),
//! and a client that opens a session (hello, configure with 10 ms telemetry, assisted mode,
//! arm), keeps it with heartbeats, and every `--reconnect-s` drops the connection and opens
//! a new one, for `--duration-s` of wall time. At the end it reports:
//!
//! - frames: telemetry and other device frames received, frames lost (gaps in `seq`),
//!   frames the client's decoder rejected, against the damage the line did (the server's
//!   link counters), and requests resent because their answer was lost;
//! - the device's own counters: host frames it rejected, by kind, and frames it could not
//!   send (`tx_dropped`, which must stay 0: the device never loses a frame for want of room);
//! - memory: the process's resident set (server and client) at the start, its largest and
//!   at the end, sampled every 10 s;
//! - lateness: the served loop's (p50, p99, max, missed periods) and the device's worst and
//!   mean step and overruns as its telemetry reports them;
//! - sessions: opened, and those that ended in a latched fault (a watchdog expiry means the
//!   link starved the device of heartbeats for longer than its timeout).
//!
//! `cargo run --release -p kneexo-harness --example soak -- --duration-s 3600`
//! (defaults: 3600 s, reconnect every 60 s, flip 1e-5 per bit, drop and dup 1e-5 per byte).

use std::time::{Duration, Instant};

use kneexo_harness::serve::{Listen, ServeOptions, Server};
use kneexo_harness::targets::line::Impairments;
use kneexo_harness::targets::remote::TcpTransport;
use kneexo_harness::targets::transport::Transport;
use kneexo_plant_sim::Params;
use kneexo_protocol::{
    Command, Config, Decoder, DeviceMessage, DeviceToHost, Feed, HostToDevice, Mode,
    PROTOCOL_VERSION, SCHEMA_ID, frame,
};

struct Options {
    duration_s: f64,
    reconnect_s: f64,
    flip_rate: f64,
    byte_rate: f64,
}

fn options() -> Options {
    let mut o = Options {
        duration_s: 3600.0,
        reconnect_s: 60.0,
        flip_rate: 1e-5,
        byte_rate: 1e-5,
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    for pair in args.chunks(2) {
        let value = || -> f64 {
            pair.get(1)
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{} needs a number", pair[0]))
        };
        match pair[0].as_str() {
            "--duration-s" => o.duration_s = value(),
            "--reconnect-s" => o.reconnect_s = value(),
            "--flip-rate" => o.flip_rate = value(),
            "--byte-rate" => o.byte_rate = value(),
            other => panic!(
                "unknown option {other}: --duration-s S --reconnect-s S --flip-rate P --byte-rate P"
            ),
        }
    }
    o
}

/// The process's resident set, kB (Linux `/proc/self/status`).
fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

/// Everything counted over the whole soak.
#[derive(Default)]
struct Counts {
    sessions: u64,
    faulted_sessions: u64,
    faults_cleared_at_start: u64,
    telemetry: u64,
    other_frames: u64,
    lost: u64,
    rejected: u64,
    resent: u64,
    device_rx_errors: [u64; 5],
    device_tx_dropped: u64,
    worst_step_us: u16,
    mean_step_us_max: u16,
    overruns: u64,
}

/// One connection's client.
struct Client {
    link: TcpTransport,
    decoder: Decoder<DeviceToHost>,
    next_id: u16,
    last_seq: Option<u16>,
    last_telemetry: Option<kneexo_protocol::Telemetry>,
    last_sent_s: f64,
}

impl Client {
    fn connect(addr: &str) -> Client {
        Client {
            link: TcpTransport::connect(addr).expect("connect to the served exo"),
            decoder: Decoder::new(),
            next_id: 1,
            last_seq: None,
            last_telemetry: None,
            last_sent_s: 0.0,
        }
    }

    fn send(&mut self, command: Command) -> u16 {
        let request_id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        let wire = frame::Frame::new(&HostToDevice {
            request_id,
            command,
        })
        .expect("a request fits a frame");
        self.link.send(wire.as_bytes()).expect("send");
        self.last_sent_s = self.link.now_s();
        request_id
    }

    /// Reads for `dt_s`, heartbeating; returns the messages that arrived.
    fn pump(&mut self, dt_s: f64, counts: &mut Counts) -> Vec<DeviceMessage> {
        let until = self.link.now_s() + dt_s;
        let mut got = Vec::new();
        while self.link.now_s() < until {
            if self.link.now_s() - self.last_sent_s >= 0.1 {
                self.send(Command::Heartbeat);
            }
            let mut rx = Vec::new();
            let step = (self.link.now_s() + 0.02).min(until);
            self.link.wait(step, &mut rx).expect("read");
            let mut input = rx.as_slice();
            while !input.is_empty() {
                match self.decoder.feed(input) {
                    Feed::Consumed => break,
                    Feed::Error { rest, .. } => {
                        counts.rejected += 1;
                        input = rest;
                    }
                    Feed::Message { message, rest } => {
                        input = rest;
                        // The first frame of a connection has no predecessor here.
                        if let Some(last) = self.last_seq {
                            counts.lost +=
                                u64::from(message.seq.wrapping_sub(last).wrapping_sub(1));
                        }
                        self.last_seq = Some(message.seq);
                        match message.message {
                            DeviceMessage::Telemetry(t) => {
                                counts.telemetry += 1;
                                self.last_telemetry = Some(t);
                            }
                            _ => counts.other_frames += 1,
                        }
                        got.push(message.message);
                    }
                }
            }
        }
        got
    }

    /// Sends `command` until its answer arrives (a lost request or answer is resent).
    fn request(&mut self, command: Command, counts: &mut Counts) -> DeviceMessage {
        for attempt in 0.. {
            if attempt > 0 {
                counts.resent += 1;
            }
            assert!(attempt < 50, "no answer to {command:?} in 50 attempts");
            let id = self.send(command);
            let until = self.link.now_s() + 0.3;
            while self.link.now_s() < until {
                for m in self.pump(0.02, counts) {
                    let answers = match m {
                        DeviceMessage::Ack { request_id }
                        | DeviceMessage::Nack { request_id, .. }
                        | DeviceMessage::Pong { request_id, .. }
                        | DeviceMessage::Config { request_id, .. } => request_id == id,
                        DeviceMessage::HelloReply(_) => matches!(command, Command::Hello { .. }),
                        _ => false,
                    };
                    if answers {
                        return m;
                    }
                }
            }
        }
        unreachable!()
    }

    /// Hello, configuration with 10 ms telemetry, assisted mode, armed. First checks that
    /// the connection starts unconnected: a request before the hello is refused.
    fn open_session(&mut self, counts: &mut Counts) {
        match self.request(Command::Ping { nonce: 1 }, counts) {
            DeviceMessage::Nack {
                reason: kneexo_protocol::NackReason::NotConnected,
                ..
            } => {}
            other => panic!("a new connection's request before its hello was answered {other:?}"),
        }
        let hello = Command::Hello {
            protocol_version: PROTOCOL_VERSION,
            schema_id: SCHEMA_ID,
        };
        match self.request(hello, counts) {
            DeviceMessage::HelloReply(r) => assert!(r.accepted, "hello refused: {r:?}"),
            other => panic!("not a hello reply: {other:?}"),
        }
        let config = Config {
            telemetry_period_ms: 10,
            ..kneexo_firmware::DEFAULT_CONFIG
        };
        // A fault latched while no client was connected (the watchdog, when the previous
        // connection ended) survives the hello: clear it (the configure and the mode are
        // the frames that resume the heartbeat first), counting it.
        for command in [Command::Configure(config), Command::SetMode(Mode::Assisted)] {
            let answer = self.request(command, counts);
            assert!(
                matches!(answer, DeviceMessage::Ack { .. }),
                "{command:?} answered {answer:?}"
            );
        }
        if self.last_telemetry.is_some_and(|t| !t.faults.is_empty()) {
            counts.faults_cleared_at_start += 1;
        }
        let answer = self.request(Command::ClearFault, counts);
        assert!(
            matches!(answer, DeviceMessage::Ack { .. }),
            "ClearFault answered {answer:?}"
        );
        let answer = self.request(Command::Arm, counts);
        assert!(
            matches!(answer, DeviceMessage::Ack { .. }),
            "Arm answered {answer:?}"
        );
        counts.sessions += 1;
    }

    /// Takes the device's own counters (since boot) and the session's outcome.
    fn close_session(&self, counts: &mut Counts) {
        let Some(t) = self.last_telemetry else {
            return;
        };
        // The device's counters run since boot (WIRE.md §5), and the served exo is not
        // power-cycled between sessions: the last session's are the soak's totals.
        let e = t.link.rx_errors;
        counts.device_rx_errors =
            [e.too_long, e.cobs, e.too_short, e.crc, e.payload].map(u64::from);
        counts.device_tx_dropped = u64::from(t.link.tx_dropped);
        counts.worst_step_us = counts.worst_step_us.max(t.worst_step_us);
        counts.mean_step_us_max = counts.mean_step_us_max.max(t.mean_step_us);
        counts.overruns = u64::from(t.overruns);
        if !t.faults.is_empty() {
            counts.faulted_sessions += 1;
        }
    }
}

fn main() {
    let o = options();
    let server = Server::bind(&ServeOptions {
        params: Params::default(),
        seed: 1,
        device: Listen::Tcp("127.0.0.1:0".parse().unwrap()),
        control: Listen::Pty,
        impairments: Impairments {
            flip_rate: o.flip_rate,
            drop_rate: o.byte_rate,
            dup_rate: o.byte_rate,
            ..Impairments::default()
        },
        link_seed: 7,
        spin: Duration::from_micros(kneexo_harness::serve::DEFAULT_SPIN_US),
        report_every: None,
        realtime: false,
        allow_remote: false,
    })
    .expect("serve");
    let addr = server
        .device_target()
        .strip_prefix("tcp:")
        .expect("a TCP device link")
        .to_string();
    let handle = server.handle();
    let thread = std::thread::spawn(move || server.run().expect("serve loop"));

    let start = Instant::now();
    let mut counts = Counts::default();
    let (mut rss_first, mut rss_max) = (0, 0);
    let mut next_sample_s = 10.0;
    while start.elapsed().as_secs_f64() < o.duration_s {
        let mut client = Client::connect(&addr);
        client.open_session(&mut counts);
        let until = (start.elapsed().as_secs_f64() + o.reconnect_s).min(o.duration_s);
        while start.elapsed().as_secs_f64() < until {
            client.pump(1.0, &mut counts);
            let now = start.elapsed().as_secs_f64();
            if now >= next_sample_s {
                let rss = rss_kb();
                if rss_first == 0 {
                    rss_first = rss;
                }
                rss_max = rss_max.max(rss);
                next_sample_s += 10.0;
            }
        }
        client.close_session(&mut counts);
    }
    let rss_end = rss_kb();
    handle.stop();
    let report = thread.join().expect("the serve loop");
    let e = counts.device_rx_errors;
    println!(
        "soak: {:.0} s of wall time, {} sessions (one connection each, every {:.0} s), {} ended with a fault latched",
        start.elapsed().as_secs_f64(),
        counts.sessions,
        o.reconnect_s,
        counts.faulted_sessions
    );
    println!(
        "sessions that found a fault latched from before their connection and cleared it: {}",
        counts.faults_cleared_at_start
    );
    println!(
        "device → host: {} telemetry + {} other frames received, {} lost (seq gaps), {} rejected by the client; line: {} bits flipped, {} bytes dropped, {} doubled",
        counts.telemetry,
        counts.other_frames,
        counts.lost,
        counts.rejected,
        report.to_host.flipped_bits,
        report.to_host.dropped,
        report.to_host.duplicated
    );
    println!(
        "host → device: rejected by the device: {} too long, {} COBS, {} too short, {} CRC, {} payload; line: {} bits flipped, {} bytes dropped, {} doubled; {} requests resent",
        e[0],
        e[1],
        e[2],
        e[3],
        e[4],
        report.to_device.flipped_bits,
        report.to_device.dropped,
        report.to_device.duplicated,
        counts.resent
    );
    println!(
        "device: frames not sent for want of room {}, worst step {} µs, largest mean step {} µs, overruns {}",
        counts.device_tx_dropped, counts.worst_step_us, counts.mean_step_us_max, counts.overruns
    );
    println!("served loop: {}", report.loop_stats);
    println!(
        "memory (resident, server and client): {} kB after 10 s, {} kB at most, {} kB at the end",
        rss_first, rss_max, rss_end
    );
    println!("clients {}, takeovers {}", report.clients, report.takeovers);
}
