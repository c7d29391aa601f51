//! The virtual serial link's impairments: one [`Pipe`] per direction between the served
//! virtual exo and its client. A pipe carries bytes at a baud rate (8N1: ten bit times a
//! byte), and, from a seeded generator so that a seed replays the same damage, flips bits,
//! drops, duplicates and delays bytes, or carries nothing at all while the link is cut. It
//! owns no IO and reads no clock: the caller passes the time.

use std::collections::VecDeque;

use kneexo_plant_sim::rng::Rng;
use kneexo_protocol::sim::{LinkDamage, LinkSetup};

/// Bit times per byte on an 8N1 line: start bit, eight data bits, stop bit.
pub const BITS_PER_BYTE: u32 = 10;
/// Bytes the sender may queue ahead of the line, like a UART's transmit FIFO.
pub const FIFO_BYTES: usize = 16;

/// What the link does to the bytes it carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Impairments {
    /// Line rate, baud (8N1); `None`: as fast as the bytes come.
    pub baud: Option<u32>,
    /// Probability that a bit is flipped.
    pub flip_rate: f64,
    /// Probability that a byte is lost.
    pub drop_rate: f64,
    /// Probability that a byte arrives twice.
    pub dup_rate: f64,
    /// Extra delay of every byte after its time on the wire, s.
    pub delay_s: f64,
}

impl Default for Impairments {
    /// The real USB serial: 115 200 baud, nothing else.
    fn default() -> Self {
        Impairments {
            baud: Some(crate::targets::transport::DEFAULT_BAUD),
            flip_rate: 0.0,
            drop_rate: 0.0,
            dup_rate: 0.0,
            delay_s: 0.0,
        }
    }
}

/// Slowest and fastest line rates a link may be given, baud (0: unlimited).
pub const MIN_BAUD: u32 = 300;
/// See [`MIN_BAUD`].
pub const MAX_BAUD: u32 = 4_000_000;
/// Largest probability of damage a link may be given: beyond one damaged bit or byte in ten
/// nothing gets through, and a typo (`1e-1` for `1e-4`) should be an error.
pub const MAX_LINK_RATE: f64 = 0.1;
/// Longest extra delay a link may be given, ms.
pub const MAX_DELAY_MS: f64 = 1_000.0;

impl Impairments {
    /// Refuses settings outside the ranges above, naming the option (`names`: baud, flip,
    /// drop, dup, delay, as the caller's user writes them).
    pub fn check(&self, names: [&str; 5]) -> Result<(), String> {
        if let Some(b) = self.baud
            && !(MIN_BAUD..=MAX_BAUD).contains(&b)
        {
            return Err(format!(
                "{} must be 0 (unlimited) or {MIN_BAUD} … {MAX_BAUD}, got {b}",
                names[0]
            ));
        }
        for (name, p) in [
            (names[1], self.flip_rate),
            (names[2], self.drop_rate),
            (names[3], self.dup_rate),
        ] {
            if !(0.0..=MAX_LINK_RATE).contains(&p) {
                return Err(format!(
                    "{name} must be 0 … {MAX_LINK_RATE} (a probability), got {p}"
                ));
            }
        }
        let delay_ms = self.delay_s * 1e3;
        if !(0.0..=MAX_DELAY_MS).contains(&delay_ms) {
            return Err(format!(
                "{} must be 0 … {MAX_DELAY_MS} ms, got {delay_ms}",
                names[4]
            ));
        }
        Ok(())
    }
}

/// Parts per billion in a probability.
const PPB: f64 = 1e9;

impl Impairments {
    /// From the simulator channel's settings.
    pub fn from_setup(setup: &LinkSetup) -> Impairments {
        Impairments {
            baud: (setup.baud > 0).then_some(setup.baud),
            flip_rate: f64::from(setup.flip_ppb) / PPB,
            drop_rate: f64::from(setup.drop_ppb) / PPB,
            dup_rate: f64::from(setup.dup_ppb) / PPB,
            delay_s: f64::from(setup.delay_us) * 1e-6,
        }
    }

    /// As the simulator channel's settings, with the damage's seed; rates round to parts
    /// per billion, the delay to µs.
    pub fn to_setup(&self, seed: u64) -> LinkSetup {
        let ppb = |p: f64| (p.clamp(0.0, 1.0) * PPB).round() as u32;
        LinkSetup {
            baud: self.baud.unwrap_or(0),
            flip_ppb: ppb(self.flip_rate),
            drop_ppb: ppb(self.drop_rate),
            dup_ppb: ppb(self.dup_rate),
            delay_us: (self.delay_s.max(0.0) * 1e6)
                .round()
                .min(f64::from(u32::MAX)) as u32,
            seed,
        }
    }
}

/// An ideal link: no baud limit, no damage, as the in-process simulator has by default.
pub const IDEAL_LINK: LinkSetup = LinkSetup {
    baud: 0,
    flip_ppb: 0,
    drop_ppb: 0,
    dup_ppb: 0,
    delay_us: 0,
    seed: 0,
};

/// What a pipe did, counted from its start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Bytes handed to the pipe.
    pub bytes_in: u64,
    /// Bytes delivered (duplicates included).
    pub bytes_out: u64,
    /// Bits flipped.
    pub flipped_bits: u64,
    /// Bytes dropped at random.
    pub dropped: u64,
    /// Bytes sent twice.
    pub duplicated: u64,
    /// Bytes lost while the link was cut.
    pub cut: u64,
}

/// One direction of the link.
pub struct Pipe {
    impairments: Impairments,
    rng: Rng,
    in_flight: VecDeque<(f64, u8)>,
    line_free_s: f64,
    up: bool,
    stats: LinkStats,
}

impl Pipe {
    /// A pipe with `impairments`, its damage drawn from `seed`.
    pub fn new(impairments: Impairments, seed: u64) -> Pipe {
        Pipe {
            impairments,
            rng: Rng::new(seed),
            in_flight: VecDeque::new(),
            line_free_s: 0.0,
            up: true,
            stats: LinkStats::default(),
        }
    }

    /// One byte's time on the wire, s (0 without a baud rate).
    pub fn byte_time_s(&self) -> f64 {
        self.impairments
            .baud
            .map_or(0.0, |b| f64::from(BITS_PER_BYTE) / f64::from(b))
    }

    /// How many bytes the sender may hand over at `now_s` without queueing more than
    /// [`FIFO_BYTES`] ahead of the line.
    pub fn room(&self, now_s: f64) -> usize {
        let byte_s = self.byte_time_s();
        if byte_s == 0.0 {
            return usize::MAX;
        }
        let ahead_s = (self.line_free_s - now_s).max(0.0);
        let free_s = FIFO_BYTES as f64 * byte_s - ahead_s;
        (free_s / byte_s).floor().max(0.0) as usize
    }

    /// Cuts the link (`false`: everything sent is lost) or restores it.
    pub fn set_up(&mut self, up: bool) {
        self.up = up;
    }

    /// Hands bytes to the line at `now_s`.
    pub fn push(&mut self, now_s: f64, bytes: &[u8]) {
        let byte_s = self.byte_time_s();
        for &byte in bytes {
            self.stats.bytes_in += 1;
            let start = self.line_free_s.max(now_s);
            self.line_free_s = start + byte_s;
            if !self.up {
                self.stats.cut += 1;
                continue;
            }
            if self.chance(self.impairments.drop_rate) {
                self.stats.dropped += 1;
                continue;
            }
            let mut b = byte;
            for bit in 0..8 {
                if self.chance(self.impairments.flip_rate) {
                    b ^= 1 << bit;
                    self.stats.flipped_bits += 1;
                }
            }
            let ready = self.line_free_s + self.impairments.delay_s;
            self.in_flight.push_back((ready, b));
            if self.chance(self.impairments.dup_rate) {
                self.stats.duplicated += 1;
                self.line_free_s += byte_s;
                self.in_flight.push_back((ready + byte_s, b));
            }
        }
    }

    /// Appends to `out` the bytes that have arrived by `now_s`.
    pub fn pop(&mut self, now_s: f64, out: &mut Vec<u8>) {
        while let Some(&(ready, b)) = self.in_flight.front() {
            if ready > now_s {
                break;
            }
            self.in_flight.pop_front();
            self.stats.bytes_out += 1;
            out.push(b);
        }
    }

    /// What the pipe did so far.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Counts bytes that crossed without the pipe's machinery (an ideal line that is up).
    fn passed(&mut self, n: usize) {
        self.stats.bytes_in += n as u64;
        self.stats.bytes_out += n as u64;
    }

    /// Takes new impairments from now on, its damage drawn afresh from `seed`; bytes in
    /// flight and the counters carry on.
    pub fn set_impairments(&mut self, impairments: Impairments, seed: u64) {
        self.impairments = impairments;
        self.rng = Rng::new(seed);
    }

    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.rng.uniform() < p
    }
}

impl LinkStats {
    /// As the simulator channel reports it (counts saturate at `u32::MAX`).
    pub fn damage(&self) -> LinkDamage {
        let c = |n: u64| n.min(u64::from(u32::MAX)) as u32;
        LinkDamage {
            bytes: c(self.bytes_in),
            flipped_bits: c(self.flipped_bits),
            dropped: c(self.dropped),
            duplicated: c(self.duplicated),
            cut: c(self.cut),
        }
    }
}

/// Both directions of the virtual serial link between a host and a virtual exo: the bytes
/// the host wrote wait until the line has room (the host side has no FIFO limit: an OS
/// buffer), then cross the host → device [`Pipe`]; the device's bytes cross the other. The
/// caller passes the time, the virtual exo's own.
pub struct Line {
    setup: LinkSetup,
    to_device: Pipe,
    to_host: Pipe,
    from_host: Vec<u8>,
    cut_until_s: f64,
    cut_by_hand: bool,
}

impl Line {
    /// A line with `setup`'s impairments; host → device damage is drawn from `setup.seed`,
    /// device → host damage from the next seed.
    pub fn new(setup: LinkSetup) -> Line {
        let imp = Impairments::from_setup(&setup);
        Line {
            setup,
            to_device: Pipe::new(imp, setup.seed),
            to_host: Pipe::new(imp, setup.seed.wrapping_add(1)),
            from_host: Vec::new(),
            cut_until_s: f64::NEG_INFINITY,
            cut_by_hand: false,
        }
    }

    /// Its settings.
    pub fn setup(&self) -> LinkSetup {
        self.setup
    }

    /// Whether the line has a baud rate (the device then sees a UART's FIFO).
    pub fn paced(&self) -> bool {
        self.setup.baud > 0
    }

    /// Whether bytes cross at once and unharmed at `now_s`: no baud rate, no damage, no
    /// delay, not cut. The in-process simulator's default, and its fast path: a tick of
    /// firmware and plant takes well under a microsecond, so the pipes' per-byte work
    /// would cost a third of its speed.
    fn transparent(&self, now_s: f64) -> bool {
        let s = &self.setup;
        s.baud == 0
            && s.flip_ppb == 0
            && s.drop_ppb == 0
            && s.dup_ppb == 0
            && s.delay_us == 0
            && !self.cut_by_hand
            && now_s >= self.cut_until_s
    }

    /// New impairments from now on, both ways; bytes in flight and counters carry on.
    pub fn set(&mut self, setup: LinkSetup) {
        let imp = Impairments::from_setup(&setup);
        self.to_device.set_impairments(imp, setup.seed);
        self.to_host
            .set_impairments(imp, setup.seed.wrapping_add(1));
        self.setup = setup;
    }

    /// Cuts the line both ways from `now_s` for `duration_s`.
    pub fn cut_for(&mut self, now_s: f64, duration_s: f64) {
        self.cut_until_s = now_s + duration_s;
    }

    /// Cuts the line (`true`) until told otherwise, or restores it.
    pub fn cut_by_hand(&mut self, cut: bool) {
        self.cut_by_hand = cut;
    }

    /// Bytes the host wrote.
    pub fn host_wrote(&mut self, bytes: &[u8]) {
        self.from_host.extend_from_slice(bytes);
    }

    /// Forgets what the host wrote and has not reached the line yet (a new client).
    pub fn forget_host_bytes(&mut self) {
        self.from_host.clear();
    }

    /// At `now_s`: puts the host's bytes on the line as it has room, and appends to `out`
    /// the bytes that reached the device.
    pub fn towards_device(&mut self, now_s: f64, out: &mut Vec<u8>) {
        if self.transparent(now_s) && self.to_device.in_flight.is_empty() {
            self.to_device.passed(self.from_host.len());
            out.append(&mut self.from_host);
            return;
        }
        let up = !self.cut_by_hand && now_s >= self.cut_until_s;
        self.to_device.set_up(up);
        self.to_host.set_up(up);
        let n = self.to_device.room(now_s).min(self.from_host.len());
        self.to_device.push(now_s, &self.from_host[..n]);
        self.from_host.drain(..n);
        self.to_device.pop(now_s, out);
    }

    /// How many bytes the device may hand over at `now_s`.
    pub fn device_room(&self, now_s: f64) -> usize {
        self.to_host.room(now_s)
    }

    /// At `now_s`: puts the device's bytes on the line and appends to `out` the bytes that
    /// reached the host.
    pub fn towards_host(&mut self, now_s: f64, bytes: &[u8], out: &mut Vec<u8>) {
        if self.transparent(now_s) && self.to_host.in_flight.is_empty() {
            self.to_host.passed(bytes.len());
            out.extend_from_slice(bytes);
            return;
        }
        self.to_host.push(now_s, bytes);
        self.to_host.pop(now_s, out);
    }

    /// Host → device and device → host counters.
    pub fn stats(&self) -> (LinkStats, LinkStats) {
        (self.to_device.stats(), self.to_host.stats())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clean(baud: Option<u32>) -> Impairments {
        Impairments {
            baud,
            ..Impairments::default()
        }
    }

    #[test]
    fn bytes_leave_at_the_baud_rate() {
        let mut p = Pipe::new(clean(Some(115_200)), 1);
        let bytes = [0x55u8; 1152];
        p.push(0.0, &bytes);
        let mut out = Vec::new();
        p.pop(0.05, &mut out);
        assert_eq!(
            out.len(),
            576,
            "half of 1152 bytes in 50 ms at 11 520 bytes/s"
        );
        p.pop(0.1, &mut out);
        assert_eq!(out, bytes);
        assert_eq!(p.room(0.0), 0);
        assert_eq!(p.room(1.0), FIFO_BYTES);
    }

    #[test]
    fn without_a_baud_rate_and_damage_the_pipe_is_transparent() {
        let mut p = Pipe::new(clean(None), 1);
        p.push(0.0, b"kneexo");
        let mut out = Vec::new();
        p.pop(0.0, &mut out);
        assert_eq!(out, b"kneexo");
        assert_eq!(p.room(0.0), usize::MAX);
    }

    #[test]
    fn damage_is_counted_and_replays_from_the_seed() {
        let imp = Impairments {
            baud: None,
            flip_rate: 0.01,
            drop_rate: 0.05,
            dup_rate: 0.05,
            delay_s: 0.0,
        };
        let run = |seed| {
            let mut p = Pipe::new(imp, seed);
            p.push(0.0, &[0u8; 10_000]);
            let mut out = Vec::new();
            p.pop(1.0, &mut out);
            (out, p.stats())
        };
        let (out, stats) = run(7);
        assert_eq!(run(7).0, out);
        assert_ne!(run(8).0, out);
        assert!(stats.dropped > 300 && stats.duplicated > 300 && stats.flipped_bits > 500);
        assert_eq!(
            stats.bytes_out,
            stats.bytes_in - stats.dropped + stats.duplicated
        );
        assert_eq!(out.len() as u64, stats.bytes_out);
        let ones: u64 = out.iter().map(|b| u64::from(b.count_ones())).sum();
        assert!(ones <= stats.flipped_bits + stats.duplicated * 8);
    }

    #[test]
    fn settings_cross_the_simulator_channel_and_back() {
        let imp = Impairments {
            baud: Some(57_600),
            flip_rate: 1e-4,
            drop_rate: 2.5e-7,
            dup_rate: 0.0,
            delay_s: 0.005,
        };
        let setup = imp.to_setup(9);
        assert_eq!(
            (setup.baud, setup.flip_ppb, setup.drop_ppb, setup.delay_us),
            (57_600, 100_000, 250, 5_000)
        );
        assert_eq!(Impairments::from_setup(&setup), imp);
        assert_eq!(Impairments::from_setup(&IDEAL_LINK).baud, None);
    }

    #[test]
    fn a_line_cut_for_a_while_loses_both_ways_then_carries_again() {
        let mut line = Line::new(Impairments::default().to_setup(1));
        line.cut_for(0.0, 0.1);
        line.host_wrote(b"hello");
        let mut at_device = Vec::new();
        line.towards_device(0.0, &mut at_device);
        let mut at_host = Vec::new();
        line.towards_host(0.0, b"telemetry", &mut at_host);
        line.towards_device(0.05, &mut at_device);
        line.towards_host(0.05, &[], &mut at_host);
        assert!(at_device.is_empty() && at_host.is_empty());
        line.host_wrote(b"again");
        line.towards_device(0.1, &mut at_device);
        line.towards_device(0.2, &mut at_device);
        assert_eq!(at_device, b"again");
        let (to_device, to_host) = line.stats();
        assert_eq!((to_device.cut, to_host.cut), (5, 9));
        assert_eq!(to_device.damage().cut, 5);
    }

    #[test]
    fn switching_between_the_transparent_path_and_the_pipes_keeps_order_and_counts() {
        let mut line = Line::new(IDEAL_LINK);
        let mut at_device = Vec::new();
        line.host_wrote(b"ab");
        line.towards_device(0.0, &mut at_device);
        assert_eq!(at_device, b"ab", "the ideal line carries at once");
        // A delay from now on: bytes queue in the pipe…
        line.set(
            Impairments {
                baud: None,
                delay_s: 0.01,
                ..Impairments::default()
            }
            .to_setup(1),
        );
        line.host_wrote(b"cd");
        line.towards_device(0.001, &mut at_device);
        // …and back to ideal while they are still in flight: they are not overtaken.
        line.set(IDEAL_LINK);
        line.host_wrote(b"ef");
        line.towards_device(0.002, &mut at_device);
        assert_eq!(at_device, b"ab");
        line.towards_device(0.011, &mut at_device);
        line.towards_device(0.012, &mut at_device);
        assert_eq!(at_device, b"abcdef");
        let (to_device, _) = line.stats();
        assert_eq!((to_device.bytes_in, to_device.bytes_out), (6, 6));
    }

    #[test]
    fn delayed_bytes_wait_and_a_cut_link_carries_nothing() {
        let mut p = Pipe::new(
            Impairments {
                baud: None,
                delay_s: 0.02,
                ..Impairments::default()
            },
            1,
        );
        p.push(0.0, b"ab");
        let mut out = Vec::new();
        p.pop(0.019, &mut out);
        assert!(out.is_empty());
        p.pop(0.02, &mut out);
        assert_eq!(out, b"ab");
        p.set_up(false);
        p.push(0.03, b"cd");
        p.pop(1.0, &mut out);
        assert_eq!(out, b"ab");
        assert_eq!(p.stats().cut, 2);
    }
}
