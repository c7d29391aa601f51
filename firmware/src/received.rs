//! Requests decoded ahead of the tick that carries them out: the split receive path of a
//! board whose control tick has no time to decode.
//!
//! On the ATmega2560 decoding a request costs 152 µs (a heartbeat) to 462 µs (a
//! `Configure`), and a `Configure`'s settings take another ≈ 0.4 ms of soft-float to
//! derive (`Settings::new`, the pressure band's two threshold searches): together more
//! than the tick's goal of 500 µs. So such a board decodes each received frame between
//! ticks ([`crate::Controller::decode_rx`]), derives a decoded `Configure`'s settings
//! there too, one [`Stage`] at a time ([`crate::Controller::prepare_decoded`]), and its
//! tick only carries out what is ready ([`crate::Controller::carry_out`]). This module owns
//! the small queue of decoded requests and the derivation of the oldest `Configure` in it.
//!
//! What a request does does not depend on when it was decoded or derived: decoding is a
//! function of the bytes, and the derivation a function of the configuration and the
//! calibration, so carried out in the same tick a request has the same effect, the same
//! answers and the same byte stream as through [`crate::Controller::handle_rx`]
//! (`tests/received.rs`). The decoder's link counters count a frame when it is decoded.

use kneexo_protocol::{Command, HostToDevice, NackReason};

use crate::pump::PressureBand;
use crate::settings::Settings;

/// Decoded requests held for their tick. Four: a request is ≥ 8 bytes on the line
/// (0.7 ms at 115 200 baud), so a board that carries out what is ready every tick holds at
/// most two; the rest is margin for a `Configure` waiting for its derivation.
pub const DECODED_LEN: usize = 4;

/// Everything a `Configure` sets (its settings and their pressure band), or why it is
/// refused.
pub type DerivedConfig = Result<(Settings, PressureBand), NackReason>;

/// The next step of a `Configure`'s derivation between ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Validating the configuration and deriving its thresholds (`Settings::new`).
    Settings,
    /// The pressure band of the derived settings, in ADC counts (`PressureBand::new`).
    Band,
}

/// How far the oldest queued `Configure` is derived.
#[derive(Debug, Clone, Copy)]
pub enum Derivation {
    /// Not begun.
    Pending,
    /// Its settings (or why it is refused).
    Settings(Result<Settings, NackReason>),
    /// Everything the `Configure` sets, or why it is refused.
    Ready(DerivedConfig),
}

/// The queue of decoded requests.
pub struct Received {
    queue: [HostToDevice; DECODED_LEN],
    head: usize,
    len: usize,
    /// The derivation of the oldest `Configure` in the queue (`Pending` when there is none).
    derivation: Derivation,
}

impl Default for Received {
    fn default() -> Self {
        Self::new()
    }
}

impl Received {
    /// Empty.
    pub const fn new() -> Received {
        Received {
            queue: [HostToDevice {
                request_id: 0,
                command: Command::Heartbeat,
            }; DECODED_LEN],
            head: 0,
            len: 0,
            derivation: Derivation::Pending,
        }
    }

    /// Whether no more request fits.
    pub fn is_full(&self) -> bool {
        self.len == DECODED_LEN
    }

    /// Appends a decoded request (the queue must not be full).
    pub fn push(&mut self, request: HostToDevice) {
        debug_assert!(!self.is_full());
        self.queue[(self.head + self.len) % DECODED_LEN] = request;
        self.len += 1;
    }

    /// The decoded requests, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &HostToDevice> {
        (0..self.len).map(move |i| &self.queue[(self.head + i) % DECODED_LEN])
    }

    /// The configuration of the oldest queued `Configure`, if any.
    fn oldest_configure(&self) -> Option<kneexo_protocol::Config> {
        self.iter().find_map(|r| match r.command {
            Command::Configure(config) => Some(config),
            _ => None,
        })
    }

    /// The next derivation step due, if a `Configure` is queued and not derived yet.
    pub fn stage_due(&self) -> Option<Stage> {
        self.oldest_configure()?;
        match self.derivation {
            Derivation::Pending => Some(Stage::Settings),
            Derivation::Settings(Ok(_)) => Some(Stage::Band),
            Derivation::Settings(Err(_)) | Derivation::Ready(_) => None,
        }
    }

    /// Runs the next derivation step of the oldest queued `Configure`; `band` derives the
    /// pressure band of its settings. Does nothing when none is due.
    pub fn derive(&mut self, band: impl FnOnce(&Settings) -> PressureBand) {
        let Some(config) = self.oldest_configure() else {
            return;
        };
        self.derivation = match self.derivation {
            Derivation::Pending => Derivation::Settings(Settings::new(config)),
            Derivation::Settings(Ok(settings)) => {
                let band = band(&settings);
                Derivation::Ready(Ok((settings, band)))
            }
            done => done,
        };
    }

    /// Whether the oldest request is ready to be carried out ([`Received::pop_ready`]).
    pub fn ready(&self) -> bool {
        self.len > 0
            && (!matches!(self.queue[self.head].command, Command::Configure(_))
                || matches!(
                    self.derivation,
                    Derivation::Ready(_) | Derivation::Settings(Err(_))
                ))
    }

    /// Takes the oldest request if it is ready to be carried out. A `Configure` is ready
    /// once its derivation is finished (settings and band, or the reason it is refused),
    /// which then waits for [`Received::take_derived`]; one whose derivation is not
    /// finished stays, and so does everything behind it. The derivation is not handed out
    /// with the request: on the ATmega2560 each copy of it (≈ 100 bytes) costs the tick
    /// ≈ 25 µs, and only a `Configure` needs it.
    pub fn pop_ready(&mut self) -> Option<HostToDevice> {
        if !self.ready() {
            return None;
        }
        let request = self.queue[self.head];
        self.head = (self.head + 1) % DECODED_LEN;
        self.len -= 1;
        Some(request)
    }

    /// The finished derivation of the `Configure` last taken by [`Received::pop_ready`]
    /// (its settings and band, or why it is refused), taken: the next `Configure` is derived
    /// afresh. `None` if there is none.
    pub fn take_derived(&mut self) -> Option<DerivedConfig> {
        match self.derivation {
            Derivation::Ready(result) => {
                self.derivation = Derivation::Pending;
                Some(result)
            }
            Derivation::Settings(Err(reason)) => {
                self.derivation = Derivation::Pending;
                Some(Err(reason))
            }
            Derivation::Pending | Derivation::Settings(Ok(_)) => None,
        }
    }
}
