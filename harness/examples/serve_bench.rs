//! Benchmarks of the served virtual exo over a real pseudo-terminal (harness/SERVE.md):
//!
//! - `latency [N] [PERIOD_MS]`: N valve commands in bench mode at 115 200 baud, each at a
//!   random phase of the telemetry period (default 10 ms; 1000 for a quiet line); for each,
//!   the time from sending it to the first telemetry frame showing it (queued in the tick
//!   that carries out the command and drives the valve, ahead of the command's ack) and to
//!   its acknowledgement (framed at the end of that tick, behind the telemetry frame, so
//!   about the telemetry frame's wire time later), split by whether the device's line was
//!   idle in the tick that carried out the command or still sending an earlier frame,
//!   against the goal of two control periods plus the command's and the telemetry frame's
//!   time on the wire.
//! - `throughput [SECONDS]`: the telemetry stream at period 1 ms ("as fast as the link
//!   takes") against the baud rate: bytes per second received against the line's capacity,
//!   telemetry frames per second, frames lost (sequence gaps), rejected, and dropped by the
//!   device for want of room, with a ping every 100 ms answered on top (and its round trip);
//!   then at 115 200 baud with more pings.
//!
//! `KNEEXO_REALTIME=1` serves under `SCHED_FIFO`. The loop's period jitter is measured by
//! `kneexo sim serve` itself (its report at Ctrl-C). Run with `--release`:
//! `cargo run --release -p kneexo-harness --example serve_bench -- latency`.

use std::time::{Duration, Instant};

use kneexo_harness::serve::{Listen, ServeHandle, ServeOptions, ServeReport, Server};
use kneexo_harness::targets::line::{BITS_PER_BYTE, Impairments};
use kneexo_harness::targets::transport::{SerialTransport, TargetSpec, Transport};
use kneexo_plant_sim::Params;
use kneexo_plant_sim::rng::Rng;
use kneexo_protocol::{
    Actuators, Command, Decoder, DeviceMessage, DeviceToHost, Feed, HostToDevice, Mode, frame,
};

/// The control period of the firmware, s.
const PERIOD_S: f64 = kneexo_firmware::CONTROL_PERIOD_US as f64 * 1e-6;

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
        spin: Duration::from_micros(kneexo_harness::serve::DEFAULT_SPIN_US),
        report_every: None,
        realtime: std::env::var_os("KNEEXO_REALTIME").is_some(),
        allow_remote: false,
    })
    .expect("server");
    let device = server.device_target();
    let handle = server.handle();
    let thread = std::thread::spawn(move || server.run().expect("server run"));
    (handle, thread, device)
}

/// One byte's time on an 8N1 line at `baud`, s.
fn byte_s(baud: u32) -> f64 {
    f64::from(BITS_PER_BYTE) / f64::from(baud)
}

/// p50 / p99 / max of durations in s, as ms.
fn percentiles(v: &[f64]) -> String {
    if v.is_empty() {
        return "—".into();
    }
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1] * 1e3;
    format!(
        "p50 {:>6.2} ms, p99 {:>6.2} ms, max {:>6.2} ms (n = {})",
        at(0.5),
        at(0.99),
        at(1.0),
        v.len()
    )
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// A device message as it arrived: host time of the read that completed it, frame length.
#[derive(Debug, Clone, Copy)]
struct Arrival {
    t: f64,
    len: usize,
    message: DeviceToHost,
}

/// A bare client: every device frame stamped as it arrives and kept with its length on the
/// wire, which the latency figures need and the session does not record, with the session's
/// loss accounting.
struct Raw {
    link: SerialTransport,
    start: Instant,
    decoder: Decoder<DeviceToHost>,
    frame: Vec<u8>,
    rx: Vec<u8>,
    next_id: u16,
    /// Arrivals since the caller last cleared it.
    log: Vec<Arrival>,
    bytes: u64,
    lost: u64,
    rejected: u64,
    last_seq: Option<u16>,
}

impl Raw {
    fn connect(device: &str, baud: u32) -> Raw {
        let TargetSpec::Serial { path, .. } = TargetSpec::parse(device).expect("target") else {
            unreachable!("the server serves a pty");
        };
        Raw {
            link: SerialTransport::open(&path, baud).expect("open the pty"),
            start: Instant::now(),
            decoder: Decoder::new(),
            frame: Vec::new(),
            rx: Vec::new(),
            next_id: 1,
            log: Vec::new(),
            bytes: 0,
            lost: 0,
            rejected: 0,
            last_seq: None,
        }
    }

    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Sends a command; returns its request id and frame length.
    fn send(&mut self, command: Command) -> (u16, usize) {
        let request_id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        let wire = frame::Frame::new(&HostToDevice {
            request_id,
            command,
        })
        .expect("fits");
        self.link.send(wire.as_bytes()).expect("send");
        (request_id, wire.as_bytes().len())
    }

    /// Reads what arrives until `until_s`, or until an arrival satisfies `done`; returns the
    /// index in [`Raw::log`] of that arrival.
    fn read_until(
        &mut self,
        until_s: f64,
        mut done: impl FnMut(&Arrival) -> bool,
    ) -> Option<usize> {
        loop {
            let now = self.now_s();
            if now >= until_s {
                return None;
            }
            self.rx.clear();
            let until_link = self.link.now_s() + (until_s - now);
            let mut rx = std::mem::take(&mut self.rx);
            self.link.wait(until_link, &mut rx).expect("read");
            let t = self.now_s();
            self.bytes += rx.len() as u64;
            let first = self.log.len();
            for &b in &rx {
                self.frame.push(b);
                if b == frame::DELIMITER {
                    self.frame_ended(t);
                }
            }
            self.rx = rx;
            if let Some(i) = (first..self.log.len()).find(|&i| done(&self.log[i])) {
                return Some(i);
            }
        }
    }

    fn frame_ended(&mut self, t: f64) {
        let raw = std::mem::take(&mut self.frame);
        let mut input = raw.as_slice();
        loop {
            match self.decoder.feed(input) {
                Feed::Consumed => break,
                Feed::Error { rest, .. } => {
                    self.rejected += 1;
                    input = rest;
                }
                Feed::Message { message, rest } => {
                    if let Some(last) = self.last_seq
                        && !matches!(message.message, DeviceMessage::HelloReply(_))
                    {
                        self.lost += u64::from(message.seq.wrapping_sub(last).wrapping_sub(1));
                    }
                    self.last_seq = Some(message.seq);
                    self.log.push(Arrival {
                        t,
                        len: raw.len(),
                        message,
                    });
                    input = rest;
                }
            }
        }
        self.frame = raw;
        self.frame.clear();
    }

    /// Sends a request and waits up to 2 s for its answer; returns it and its index in the
    /// log.
    fn request(&mut self, command: Command) -> (DeviceMessage, usize) {
        let (id, _) = self.send(command);
        let i = self
            .read_until(self.now_s() + 2.0, |a| answers(&a.message.message, id))
            .unwrap_or_else(|| panic!("no answer to {command:?} within 2 s"));
        (self.log[i].message.message, i)
    }

    fn ok(&mut self, command: Command) {
        let (answer, _) = self.request(command);
        assert!(
            matches!(
                answer,
                DeviceMessage::Ack { .. } | DeviceMessage::HelloReply(_)
            ),
            "{command:?}: {answer:?}"
        );
    }

    fn hello(&mut self) {
        let local = kneexo_protocol::handshake::Identity::LOCAL;
        self.ok(Command::Hello {
            protocol_version: local.protocol_version,
            schema_id: local.schema_id,
        });
    }

    fn configure_period(&mut self, period_ms: u16) {
        let mut config = kneexo_firmware::DEFAULT_CONFIG;
        config.telemetry_period_ms = period_ms;
        self.ok(Command::Configure(config));
    }
}

/// Whether `m` answers request `id`.
fn answers(m: &DeviceMessage, id: u16) -> bool {
    m.request_id() == Some(id)
}

/// One valve command's figures.
struct Sample {
    ack_s: f64,
    seen_s: f64,
    /// The ack arrived after the telemetry frame showing the command (its tick's answers go
    /// out behind its telemetry).
    ack_after_seen: bool,
    /// The device's line was still sending an earlier frame in the tick that carried out the
    /// command.
    busy: bool,
    /// How much longer that frame was on the wire then, s (device time).
    ahead_s: f64,
    /// The goal for this command: 2 periods + its frame's and the telemetry frame's wire time.
    goal_s: f64,
}

fn latency(n: usize, period_ms: u16) {
    let baud = 115_200;
    let byte = byte_s(baud);
    let (handle, thread, device) = serve(baud);
    let mut raw = Raw::connect(&device, baud);
    raw.hello();
    raw.ok(Command::Disarm);
    raw.ok(Command::SetMode(Mode::Bench));
    raw.configure_period(period_ms);
    raw.ok(Command::Arm);
    let mut rng = Rng::new(7);
    let words = [0b0000_0101u8, 0b0000_1010];
    let mut samples = Vec::new();
    let (mut cmd_len, mut tel_len, mut ack_len) = (0, 0, 0);
    for i in 0..n {
        let word = Actuators::from_bits(words[i % 2]).expect("valves");
        // Send at a random phase of the telemetry period (of at most 50 ms: the heartbeat
        // before it feeds the 250 ms watchdog).
        raw.send(Command::Heartbeat);
        let spread_s = f64::from(period_ms.min(50)) * 1e-3;
        let idle = raw.now_s() + 0.002 + spread_s * rng.uniform();
        raw.read_until(idle, |_| false);
        // Keep the last frames: the one ahead of this command may have arrived already.
        let keep = raw.log.len().saturating_sub(4);
        raw.log.drain(..keep);
        // What arrives from here on may show this command; what came before cannot.
        let first = raw.log.len();
        let t_sent = raw.now_s();
        let (id, len) = raw.send(Command::Bench { actuators: word });
        let ack = raw
            .read_until(t_sent + 1.0, |a| answers(&a.message.message, id))
            .expect("an ack within 1 s");
        assert!(
            matches!(raw.log[ack].message.message, DeviceMessage::Ack { .. }),
            "{:?}",
            raw.log[ack].message
        );
        let shows = |a: &Arrival| matches!(a.message.message, DeviceMessage::Telemetry(t) if t.actuators == word);
        // It normally came ahead of the ack (or in the same read); it comes after the ack
        // only if the device deferred it for want of room.
        let seen = (first..raw.log.len())
            .find(|&i| shows(&raw.log[i]))
            .or_else(|| raw.read_until(t_sent + 1.0, shows))
            .expect("telemetry within 1 s");
        // Whether the line was busy, on the device's clock: the telemetry frame showing the
        // valve was queued in the tick that carried out the command; the last telemetry
        // frame before it went on the line in its own tick (the line takes a frame at
        // once when idle) and kept it busy for its length.
        let DeviceMessage::Telemetry(shown) = raw.log[seen].message.message else {
            unreachable!()
        };
        let ahead_s = raw.log[..seen]
            .iter()
            .rev()
            .find_map(|a| match a.message.message {
                DeviceMessage::Telemetry(t) => Some(
                    t.time_us as f64 * 1e-6 + a.len as f64 * byte - shown.time_us as f64 * 1e-6,
                ),
                _ => None,
            })
            .unwrap_or(0.0)
            .max(0.0);
        cmd_len = cmd_len.max(len);
        ack_len = ack_len.max(raw.log[ack].len);
        tel_len = tel_len.max(raw.log[seen].len);
        samples.push(Sample {
            ack_s: raw.log[ack].t - t_sent,
            seen_s: raw.log[seen].t - t_sent,
            ack_after_seen: seen < ack,
            busy: ahead_s > 0.0,
            ahead_s,
            goal_s: 2.0 * PERIOD_S + (len + raw.log[seen].len) as f64 * byte,
        });
    }
    raw.ok(Command::Disarm);
    raw.ok(Command::SetMode(Mode::Unassisted));
    handle.stop();
    let report = thread.join().expect("server");

    let pick = |f: &dyn Fn(&Sample) -> bool, v: &dyn Fn(&Sample) -> f64| -> Vec<f64> {
        samples.iter().filter(|s| f(s)).map(v).collect()
    };
    let all = |_: &Sample| true;
    let idle = |s: &Sample| !s.busy;
    let busy = |s: &Sample| s.busy;
    let goal = 2.0 * PERIOD_S + (cmd_len + tel_len) as f64 * byte;
    let met = |f: &dyn Fn(&Sample) -> bool| {
        let v: Vec<&Sample> = samples.iter().filter(|s| f(s)).collect();
        let ok = v.iter().filter(|s| s.seen_s <= s.goal_s).count();
        format!(
            "{ok} of {} ({:.0} %)",
            v.len(),
            100.0 * ok as f64 / v.len().max(1) as f64
        )
    };
    println!(
        "command-to-effect at {baud} baud over a pty ({n} valve commands, bench mode, telemetry period {period_ms} ms):"
    );
    println!(
        "  command → first telemetry showing it (queued in that tick): {}",
        percentiles(&pick(&all, &|s| s.seen_s))
    );
    println!(
        "    line idle when the command arrived:                      {}",
        percentiles(&pick(&idle, &|s| s.seen_s))
    );
    println!(
        "    line busy with an earlier frame:                         {}",
        percentiles(&pick(&busy, &|s| s.seen_s))
    );
    if samples.iter().any(busy) {
        println!(
            "    cost of the busy line: median +{:.2} ms; the frame ahead still had median {:.2} ms, max {:.2} ms on the wire",
            (median(&pick(&busy, &|s| s.seen_s)) - median(&pick(&idle, &|s| s.seen_s))) * 1e3,
            median(&pick(&busy, &|s| s.ahead_s)) * 1e3,
            pick(&busy, &|s| s.ahead_s).into_iter().fold(0.0, f64::max) * 1e3
        );
    }
    println!(
        "  goal: 2 periods + bench command ({cmd_len} B, {:.2} ms) + telemetry frame ({tel_len} B, {:.2} ms) on the wire = {:.2} ms",
        cmd_len as f64 * byte * 1e3,
        tel_len as f64 * byte * 1e3,
        goal * 1e3
    );
    println!(
        "  within the goal (each with its own frame lengths): all {}, idle {}, busy {}",
        met(&all),
        met(&idle),
        met(&busy)
    );
    let with_ahead = samples
        .iter()
        .filter(|s| s.seen_s <= s.goal_s + s.ahead_s)
        .count();
    println!(
        "  within 2 periods + the wire time of every frame on the way (the command, the rest of a frame already on the line, the telemetry): {with_ahead} of {n} ({:.0} %)",
        100.0 * with_ahead as f64 / n.max(1) as f64
    );
    println!(
        "  of it on the wire in any case: command + telemetry = {:.2} ms (the telemetry goes ahead of the ack); the rest is the wait for the tick, the served loop's 250 µs line steps each way, and the pty",
        (cmd_len + tel_len) as f64 * byte * 1e3
    );
    let behind = samples.iter().filter(|s| s.ack_after_seen).count();
    println!(
        "  command → its ack (framed in that tick, behind its telemetry): {}",
        percentiles(&pick(&all, &|s| s.ack_s))
    );
    println!(
        "    the ack followed the telemetry showing it in {behind} of {n}, by {}; on the wire: command + telemetry + ack ({ack_len} B, {:.2} ms) = {:.2} ms",
        percentiles(&pick(&|s: &Sample| s.ack_after_seen, &|s| s.ack_s - s.seen_s)),
        ack_len as f64 * byte * 1e3,
        (cmd_len + tel_len + ack_len) as f64 * byte * 1e3
    );
    println!("  server loop: {}", report.loop_stats);
}

/// One row of the throughput table: the device's stream at period 1 ms over `baud`, with
/// `pings_per_s` pings answered on top, measured over `seconds`.
fn measure(baud: u32, pings_per_s: u32, seconds: f64) {
    let (handle, thread, device) = serve(baud);
    let mut raw = Raw::connect(&device, baud);
    raw.hello();
    raw.configure_period(1);
    let every_s = 1.0 / f64::from(pings_per_s.max(1));
    let window = |raw: &mut Raw, until: f64, pings: &mut Vec<(u16, f64)>| {
        let mut next_heartbeat = raw.now_s();
        let mut next_ping = raw.now_s();
        loop {
            let now = raw.now_s();
            if now >= until {
                return;
            }
            if now >= next_heartbeat {
                raw.send(Command::Heartbeat);
                next_heartbeat += 0.05;
            }
            if pings_per_s > 0 && now >= next_ping {
                let nonce = pings.len() as u32;
                let (id, _) = raw.send(Command::Ping { nonce });
                pings.push((id, now));
                next_ping += every_s;
            }
            let wake = next_heartbeat.min(if pings_per_s > 0 { next_ping } else { until });
            raw.read_until(wake.min(until), |_| false);
            // Keep the log short: only what the figures need.
            raw.log.retain(|a| {
                matches!(
                    a.message.message,
                    DeviceMessage::Pong { .. } | DeviceMessage::Telemetry(_)
                )
            });
        }
    };
    // Let the stream settle, then count.
    let mut pings = Vec::new();
    let settled = raw.now_s() + 0.5;
    window(&mut raw, settled, &mut pings);
    pings.clear();
    raw.log.clear();
    let (lost0, rejected0, bytes0) = (raw.lost, raw.rejected, raw.bytes);
    let t_start = raw.now_s();
    window(&mut raw, t_start + seconds, &mut pings);
    let elapsed = raw.now_s() - t_start;
    let received = (raw.bytes - bytes0) as f64;
    let telemetry: Vec<_> = raw
        .log
        .iter()
        .filter_map(|a| match a.message.message {
            DeviceMessage::Telemetry(t) => Some(t),
            _ => None,
        })
        .collect();
    let frames = telemetry.len();
    let dropped = telemetry.last().map_or(0, |t| t.link.tx_dropped);
    // The pongs of the last pings may still be on the way.
    raw.read_until(raw.now_s() + 0.3, |_| false);
    let rtt: Vec<f64> = pings
        .iter()
        .filter_map(|&(id, sent)| {
            raw.log
                .iter()
                .find(|a| answers(&a.message.message, id))
                .map(|a| a.t - sent)
        })
        .collect();
    let (lost, rejected) = (raw.lost - lost0, raw.rejected - rejected0);
    handle.stop();
    thread.join().expect("server");
    let capacity = f64::from(baud) / f64::from(BITS_PER_BYTE);
    let rate = received / elapsed;
    let rtt_text = match rtt.iter().copied().reduce(f64::max) {
        None => "—".to_string(),
        Some(max) => format!("{:.1} / {:.1}", median(&rtt) * 1e3, max * 1e3),
    };
    println!(
        "  {baud:>6}  {pings_per_s:>7}   {capacity:>8.0}   {rate:>8.0}   {:>4.0} %   {:>6.0}   {lost:>4}  {rejected:>8}  {dropped:>10}   {:>4}/{:<4}  {rtt_text:>13}",
        100.0 * rate / capacity,
        frames as f64 / elapsed,
        rtt.len(),
        pings.len(),
    );
}

fn throughput(seconds: f64) {
    println!(
        "device → host stream: telemetry period 1 ms (as fast as the link takes) plus pongs, {seconds} s each:"
    );
    println!(
        "    baud  pings/s   capacity   received   share   tel./s   lost  rejected  tx_dropped   pongs      rtt p50/max"
    );
    println!(
        "                       B/s        B/s                                                                 ms"
    );
    for baud in [
        921_600u32, 460_800, 230_400, 115_200, 57_600, 38_400, 19_200, 9_600,
    ] {
        measure(baud, 10, seconds);
    }
    for pings in [100, 300] {
        measure(115_200, pings, seconds);
    }
}

/// How long the machine takes the CPU away from a thread that does nothing but read the
/// clock, like the kernel's hardware-latency detector: under `SCHED_FIFO` where permitted
/// (so that no ordinary task preempts it), spinning 800 µs of every millisecond and sleeping
/// the rest (a FIFO thread spinning all the time is throttled by the kernel, 50 ms a second),
/// every gap between two clock reads is time the thread did not run. What this loop sees,
/// no paced loop on this machine can avoid.
fn stalls(seconds: f64) {
    let fifo = kneexo_harness::serve::make_realtime();
    let spin = Duration::from_micros(800);
    let rest = Duration::from_micros(200);
    let start = Instant::now();
    let (mut spun, mut over_100us, mut over_1ms, mut worst) =
        (Duration::ZERO, 0u64, 0u64, Duration::ZERO);
    while start.elapsed().as_secs_f64() < seconds {
        let window = Instant::now();
        let mut last = window;
        while last - window < spin {
            let now = Instant::now();
            let gap = now - last;
            if gap >= Duration::from_micros(100) {
                over_100us += 1;
            }
            if gap >= Duration::from_millis(1) {
                over_1ms += 1;
            }
            worst = worst.max(gap);
            last = now;
        }
        spun += last - window;
        std::thread::sleep(rest);
    }
    println!(
        "clock-reading loop, {seconds} s ({} spinning), {}: gaps ≥ 100 µs {over_100us}, ≥ 1 ms {over_1ms}, longest {} µs",
        format_args!("{:.1} s", spun.as_secs_f64()),
        match fifo {
            Ok(()) => "SCHED_FIFO".to_string(),
            Err(e) => format!("default scheduling ({e})"),
        },
        worst.as_micros()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize| args.get(i).and_then(|a| a.parse::<f64>().ok());
    match args.first().map(String::as_str) {
        Some("latency") => latency(
            arg(1).map_or(200, |n| n as usize),
            arg(2).map_or(10, |p| p as u16),
        ),
        Some("throughput") => throughput(arg(1).unwrap_or(5.0)),
        Some("stalls") => stalls(arg(1).unwrap_or(60.0)),
        _ => eprintln!(
            "usage: serve_bench latency [N] [PERIOD_MS] | throughput [SECONDS] | stalls [SECONDS]"
        ),
    }
}
