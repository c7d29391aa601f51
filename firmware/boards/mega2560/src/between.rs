//! What the main loop does between control ticks, in the idle time of each period:
//! receiving and decoding the host's requests, deriving a `Configure`'s settings, and
//! framing the queued messages — each piece of work begun only if its estimated time still
//! ends [`MARGIN_US`] before the next compare match, so none of it ever delays a tick.
//!
//! - **Receiving**: every received byte but a frame delimiter is fed to the core's decoder
//!   at once (it only gathers them, a few µs a byte); a delimiter, whose feeding decodes
//!   the frame (COBS, CRC and postcard: 121 µs for a heartbeat's 8 B and 353 µs for a
//!   `Configure`'s 27 B in the probe), waits until that fits (`Controller::decode_rx`). The
//!   request goes to the core's queue of decoded requests.
//! - **Carrying out**: the oldest decoded request that is ready
//!   (`Controller::carry_out_next`), one at a time, stamped with the next tick's time: that
//!   tick's step is the first to act on it, and its answer waits for that step's end, so
//!   on the wire it is as if the tick had carried it out. On the board it takes 75–290 µs
//!   (an arm, an emergency stop, a hello into a session: their events; a calibration
//!   written to the EEPROM), which the tick no longer carries.
//! - **Deriving**: a decoded `Configure` waits for its settings (`Settings::new`, 236 µs in
//!   the probe) and its pressure band (two soft-float threshold searches), each a stage of
//!   its own (`Controller::prepare_decoded`); the request is carried out after both, and
//!   acknowledged at the end of the next tick.
//! - **Framing**: the next piece of the oldest queued message (`Controller::frame_piece`):
//!   a piece of its serialization (a telemetry frame has six, the longest ≈ 110 µs in the
//!   probe; the first also converts the frame's readings to wire units, 163 µs with that,
//!   and is scheduled on a time model of its own, `Controller::next_piece_converts`), or
//!   32 bytes of its CRC or COBS (≈ 65 µs). Framed a piece at a time, a frame
//!   never needs one long stretch of idle time: a period after even a slow tick has room
//!   for several pieces, and a telemetry frame (≈ 10 pieces) is sent within a period or two.
//!
//! Receiving comes first (a request waits for nothing else), then carrying out, then
//! deriving, then framing; a kind of work whose estimate does not fit the time left lets
//! the next kind try.
//!
//! Each kind of work has its own [`Cost`] model, `fixed + len × per_byte` in the bytes it
//! handles, started from the probe's figures and raised by every piece of work that took
//! longer than estimated (measured on Timer1, interrupts included), so no work measured so
//! far is ever estimated short. An estimate is capped (`Cost::cap_us`), so that one piece
//! of work slowed by an unusual burst of interrupts cannot raise a model past every
//! period's idle time and stop that work for good; a piece that really takes longer than
//! its cap shows as a late tick, which the processor-in-the-loop tests count.

use kneexo_firmware::Controller;
use kneexo_firmware::received::Stage;
use kneexo_protocol::frame::DELIMITER;

use crate::{clock, serial};

/// Kept free before the next compare match for the interrupts that run meanwhile, µs.
pub const MARGIN_US: u32 = 50;

/// The time model of one kind of work.
struct Cost {
    fixed_us: u32,
    /// Per byte, 1/256 µs.
    per_byte_q8: u32,
    /// Work on this many bytes or more raises the per-byte cost when it took longer than
    /// estimated, shorter work the fixed cost.
    long_len: u32,
    /// The longest estimate, µs.
    cap_us: u32,
}

impl Cost {
    /// The estimated time of work on `len` bytes, µs.
    fn estimate_us(&self, len: u32) -> u32 {
        (self.fixed_us + (self.per_byte_q8 * len).div_ceil(256)).min(self.cap_us)
    }

    /// Work on `len` bytes took `took_us`: raises the model until its estimate matches.
    fn learn(&mut self, len: u32, estimate_us: u32, took_us: u32) {
        if took_us <= estimate_us {
            return;
        }
        if len >= self.long_len {
            self.per_byte_q8 = (took_us.saturating_sub(self.fixed_us) * 256).div_ceil(len);
        } else {
            self.fixed_us += took_us - estimate_us;
        }
    }
}

/// The longest estimate of a framing piece, µs: a piece measured slower than this (one
/// slowed by a burst of interrupts) raises the model no further, so framing never stops
/// for want of a stretch that long.
const FRAMING_CAP_US: u32 = 300;
/// The longest estimate of a decoding or a derivation stage, µs: begun after any tick of
/// up to 0.4 ms, so a request is not held up by a slower armed tick.
const RECEIVE_CAP_US: u32 = kneexo_firmware::CONTROL_PERIOD_US - MARGIN_US - 400;

/// The longest estimate of a request's carrying out, µs: the longest measured (a hello
/// into an armed session, ≈ 290 µs) with room for interrupts. A model raised further by a
/// burst of interrupts would leave a request, an emergency stop among them, waiting for a
/// period whose tick ends early enough: at the decoding's cap of 550 µs, the emergency stop
/// scenario's fault event left the board 7 ms later.
const CARRY_OUT_CAP_US: u32 = 350;

/// The main loop's work between ticks and its time models.
pub struct Between {
    /// Bytes of the frame being received fed so far.
    frame_len: usize,
    /// Its delimiter came and waits to be fed.
    delimiter_due: bool,
    decode: Cost,
    carry_out: Cost,
    derive_settings: Cost,
    derive_band: Cost,
    framing: Cost,
    /// A telemetry frame's first piece, which converts its readings first: the longest
    /// piece, on a model of its own, so that it does not raise every other piece's.
    converting: Cost,
}

impl Between {
    /// Models at the probe's figures (firmware/README.md, "Step time"), with room for the
    /// interrupts: a frame's decoding at its delimiter ≈ 12 µs a byte over ≈ 23 µs fixed (a
    /// heartbeat's 8 B 121 µs, a `Configure`'s 27 B 353 µs), taken as 40 µs + 13 µs/B; a
    /// request's carrying out (the longest, a hello into an armed session, 286 µs on the
    /// board's test build) as 320 µs; `Settings::new` 236 µs, taken
    /// as 280 µs; the band's two threshold searches as 250 µs; a framing piece (an event or
    /// answer's whole message ≈ 100 µs, a telemetry frame's link counters ≈ 110 µs) as
    /// 130 µs; a telemetry frame's first piece (its readings converted: the encoder counts,
    /// forces, pressure, the knees' velocities and the mean step time, then its first
    /// piece, 163 µs) as 190 µs. That piece has a model of its own because a model
    /// schedules each of its pieces at the longest it has seen: in one model with the
    /// others it made every piece wait for a gap that long, the board framed less per
    /// period, and a fault's report reached the host later (firmware/README.md, "Step time
    /// on the board").
    pub const fn new() -> Between {
        Between {
            frame_len: 0,
            delimiter_due: false,
            decode: Cost {
                fixed_us: 40,
                per_byte_q8: 13 * 256,
                long_len: 16,
                cap_us: RECEIVE_CAP_US,
            },
            carry_out: Cost {
                fixed_us: 320,
                per_byte_q8: 0,
                long_len: u32::MAX,
                cap_us: CARRY_OUT_CAP_US,
            },
            derive_settings: Cost {
                fixed_us: 280,
                per_byte_q8: 0,
                long_len: u32::MAX,
                cap_us: RECEIVE_CAP_US,
            },
            derive_band: Cost {
                fixed_us: 250,
                per_byte_q8: 0,
                long_len: u32::MAX,
                cap_us: RECEIVE_CAP_US,
            },
            framing: Cost {
                fixed_us: 130,
                per_byte_q8: 0,
                long_len: u32::MAX,
                cap_us: FRAMING_CAP_US,
            },
            converting: Cost {
                fixed_us: 190,
                per_byte_q8: 0,
                long_len: u32::MAX,
                cap_us: FRAMING_CAP_US,
            },
        }
    }

    /// One pass of the loop between ticks (the last compare match at `tick_us`): takes the
    /// received bytes, then does the first piece of work that is due and fits. Returns
    /// whether a request was decoded (the test build inspects it).
    pub fn run(&mut self, controller: &mut Controller, tick_us: u64) -> bool {
        self.take_received(controller);
        // Each kind of work that does not fit now leaves the time to the next: a decoding
        // that waits for a longer gap must not hold up a framing that fits this one.
        if self.delimiter_due {
            let len = self.frame_len;
            if let Some(decoded) = self.timed(Work::Decode, len, tick_us, |b| b.decode(controller))
            {
                return decoded;
            }
        }
        if controller.request_ready() {
            // Stamped with the next tick's time: that tick's step is the first to act on it,
            // and its answer waits for that step's end (`Controller::carry_out_next`).
            let next_tick_us = tick_us + kneexo_firmware::CONTROL_PERIOD_US as u64;
            if self
                .timed(Work::CarryOut, 0, tick_us, |_| {
                    controller.carry_out_next(next_tick_us)
                })
                .is_some()
            {
                return false;
            }
        }
        if let Some(stage) = controller.stage_due() {
            let work = match stage {
                Stage::Settings => Work::Settings,
                Stage::Band => Work::Band,
            };
            if self
                .timed(work, 0, tick_us, |_| controller.prepare_decoded())
                .is_some()
            {
                return false;
            }
        }
        if controller.queued_messages() > 0 {
            let work = if controller.next_piece_converts() {
                Work::Converting
            } else {
                Work::Framing
            };
            self.timed(work, 0, tick_us, |_| controller.frame_piece());
        }
        false
    }

    /// Feeds received bytes to the core's decoder up to a frame delimiter, which waits.
    fn take_received(&mut self, controller: &mut Controller) {
        while !self.delimiter_due {
            let Some(byte) = serial::receive_byte() else {
                return;
            };
            if byte == DELIMITER {
                self.delimiter_due = true;
            } else {
                controller.decode_rx(&[byte]);
                self.frame_len += 1;
            }
        }
    }

    /// Feeds the waiting delimiter; true when a request was decoded. While the core's
    /// queue is full the delimiter waits.
    fn decode(&mut self, controller: &mut Controller) -> bool {
        let before = controller.decoded_requests().count();
        if controller.decode_rx(&[DELIMITER]) == 0 {
            return false;
        }
        self.frame_len = 0;
        self.delimiter_due = false;
        controller.decoded_requests().count() > before
    }

    /// Runs `work` on `len` bytes if its estimate ends [`MARGIN_US`] before the next
    /// compare match, and learns from its time; `None` when it did not fit.
    fn timed<T>(
        &mut self,
        kind: Work,
        len: usize,
        tick_us: u64,
        work: impl FnOnce(&mut Self) -> T,
    ) -> Option<T> {
        let len = len as u32;
        let start_us = clock::now_us();
        let into_tick_us = (start_us - tick_us).min(u32::MAX as u64) as u32;
        let estimate_us = self.cost(kind).estimate_us(len);
        if into_tick_us + estimate_us + MARGIN_US > kneexo_firmware::CONTROL_PERIOD_US {
            return None;
        }
        let result = work(self);
        let took_us = (clock::now_us() - start_us).min(u32::MAX as u64) as u32;
        self.cost(kind).learn(len, estimate_us, took_us);
        Some(result)
    }

    fn cost(&mut self, kind: Work) -> &mut Cost {
        match kind {
            Work::Decode => &mut self.decode,
            Work::CarryOut => &mut self.carry_out,
            Work::Settings => &mut self.derive_settings,
            Work::Band => &mut self.derive_band,
            Work::Framing => &mut self.framing,
            Work::Converting => &mut self.converting,
        }
    }
}

/// The kinds of work between ticks, one [`Cost`] each.
#[derive(Clone, Copy)]
enum Work {
    Decode,
    CarryOut,
    Settings,
    Band,
    Framing,
    Converting,
}
