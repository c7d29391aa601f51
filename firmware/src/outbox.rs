//! The transmit side: every device message is numbered (`seq`), framed at once and queued as
//! bytes in a fixed ring the board drains at its own pace.
//!
//! Answers (hello replies, acks, nacks, pongs) always go out; events and telemetry only
//! while a session is open (after an accepted hello). Telemetry leaves room in the ring for
//! [`EVENT_RESERVE`] bytes so that a telemetry stream never crowds out the events that
//! follow it. A message that does not fit is dropped and counted (`tx_dropped`); its `seq`
//! is used anyway, so the host sees the gap.

use kneexo_protocol::frame::{self, MAX_FRAME_LEN};
use kneexo_protocol::{DeviceMessage, DeviceToHost, Event, EventKind, Telemetry};

/// Size of the transmit ring, bytes.
pub const TX_BUFFER_LEN: usize = 256;
/// Bytes kept free for events and answers when telemetry is queued.
pub const EVENT_RESERVE: usize = 96;

/// The transmit ring and the sequence counter.
pub struct Outbox {
    ring: [u8; TX_BUFFER_LEN],
    head: usize,
    len: usize,
    seq: u16,
    open: bool,
    dropped: u32,
}

impl Default for Outbox {
    fn default() -> Self {
        Self::new()
    }
}

impl Outbox {
    /// Empty, session closed.
    pub const fn new() -> Outbox {
        Outbox {
            ring: [0; TX_BUFFER_LEN],
            head: 0,
            len: 0,
            seq: 0,
            open: false,
            dropped: 0,
        }
    }

    /// Opens or closes the stream of events and telemetry.
    pub fn set_open(&mut self, open: bool) {
        self.open = open;
    }

    /// Whether events and telemetry are sent.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Queues an answer to a request.
    pub fn answer(&mut self, message: DeviceMessage) {
        self.push(message, 0);
    }

    /// Queues an event, if a session is open.
    pub fn event(&mut self, now_us: u64, kind: EventKind) {
        if self.open {
            self.push(
                DeviceMessage::Event(Event {
                    time_us: now_us,
                    kind,
                }),
                0,
            );
        }
    }

    /// Queues a telemetry frame, if a session is open.
    pub fn telemetry(&mut self, telemetry: Telemetry) {
        if self.open {
            self.push(DeviceMessage::Telemetry(telemetry), EVENT_RESERVE);
        }
    }

    /// Messages dropped for lack of room (or too long to frame).
    pub fn dropped(&self) -> u32 {
        self.dropped
    }

    /// The next bytes to send: a contiguous run from the ring's head (the rest follows once
    /// these are consumed).
    pub fn pending(&self) -> &[u8] {
        let end = (self.head + self.len).min(TX_BUFFER_LEN);
        &self.ring[self.head..end]
    }

    /// Marks `n` bytes of [`Outbox::pending`] as sent.
    pub fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.head = (self.head + n) % TX_BUFFER_LEN;
        self.len -= n;
        if self.len == 0 {
            self.head = 0;
        }
    }

    fn push(&mut self, message: DeviceMessage, reserve: usize) {
        let seq = self.seq;
        self.seq = seq.wrapping_add(1);
        let mut bytes = [0u8; MAX_FRAME_LEN];
        let fits = match frame::encode(&DeviceToHost { seq, message }, &mut bytes) {
            Ok(n) if self.len + n + reserve <= TX_BUFFER_LEN => Some(n),
            _ => None,
        };
        let Some(n) = fits else {
            self.dropped = self.dropped.saturating_add(1);
            return;
        };
        for &b in &bytes[..n] {
            self.ring[(self.head + self.len) % TX_BUFFER_LEN] = b;
            self.len += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kneexo_protocol::decoder::{Decoder, Feed};

    fn drain(outbox: &mut Outbox) -> Vec<DeviceToHost> {
        let mut decoder = Decoder::<DeviceToHost>::new();
        let mut got = Vec::new();
        loop {
            let chunk = outbox.pending().to_vec();
            if chunk.is_empty() {
                return got;
            }
            let mut input = &chunk[..];
            while let Feed::Message { message, rest } = decoder.feed(input) {
                got.push(message);
                input = rest;
            }
            outbox.consume(chunk.len());
        }
    }

    #[test]
    fn frames_survive_the_ring_wrapping_and_seq_counts_up() {
        let mut outbox = Outbox::new();
        let mut next = 0u16;
        for round in 0..40u16 {
            outbox.answer(DeviceMessage::Ack { request_id: round });
            outbox.answer(DeviceMessage::Pong {
                request_id: round,
                nonce: 0xdead_beef,
            });
            for m in drain(&mut outbox) {
                assert_eq!(m.seq, next);
                next += 1;
            }
        }
        assert_eq!(next, 80);
        assert_eq!(outbox.dropped(), 0);
    }

    #[test]
    fn a_full_ring_drops_and_leaves_a_gap_in_seq() {
        let mut outbox = Outbox::new();
        for id in 0..100 {
            outbox.answer(DeviceMessage::Ack { request_id: id });
        }
        assert!(outbox.dropped() > 0);
        let got = drain(&mut outbox);
        assert_eq!(got.len() as u32 + outbox.dropped(), 100);
        outbox.answer(DeviceMessage::Ack { request_id: 0 });
        assert_eq!(drain(&mut outbox)[0].seq, 100);
    }

    #[test]
    fn events_wait_for_an_open_session() {
        let mut outbox = Outbox::new();
        outbox.event(1, EventKind::ArmChanged { armed: false });
        assert!(outbox.pending().is_empty());
        outbox.set_open(true);
        outbox.event(1, EventKind::ArmChanged { armed: false });
        assert!(!outbox.pending().is_empty());
    }
}
