//! The device end of the link: decodes host frames and gates them through the handshake
//! (`kneexo_protocol::handshake`).
//!
//! A `Hello` is always answered with a `HelloReply`; it (re)starts the session, open when
//! version and schema match, refused otherwise. Before an accepted hello every other
//! command is refused with `NotConnected` (`VersionMismatch` after a refused hello), except
//! `Heartbeat`, which is never answered (WIRE.md §5). What passes the gate goes to the
//! controller. Answers go to the outbox, which frames them at the end of the tick, after the
//! tick's telemetry frame (`crate::outbox`); the session opens or closes at once.

use kneexo_protocol::decoder::{Decoder, Feed};
use kneexo_protocol::handshake::{self, Identity};
use kneexo_protocol::{
    Board as BoardKind, Command, HostToDevice, LinkCounters, NackReason, ResetCause,
};

use crate::outbox::{Answer, Outbox};

/// The state of the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Session {
    /// No hello yet.
    Closed,
    /// The last hello did not match.
    Refused,
    /// The last hello matched.
    Open,
}

/// What a decoded frame means for the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// A hello was answered; the session restarted, open or refused.
    Hello {
        /// Whether it is open.
        accepted: bool,
    },
    /// A command of an open session, to carry out.
    Command {
        /// Echo in the answer.
        request_id: u16,
        /// What to do.
        command: Command,
    },
    /// Refused (and answered) or ignored here.
    Handled,
}

/// Decoder and session.
pub struct Endpoint {
    decoder: Decoder<HostToDevice>,
    session: Session,
    board: BoardKind,
    reset_cause: ResetCause,
}

impl Endpoint {
    /// A closed link on a board whose reset cause is not known yet.
    pub const fn new(board: BoardKind) -> Endpoint {
        Endpoint {
            decoder: Decoder::new(),
            session: Session::Closed,
            board,
            reset_cause: ResetCause::Unknown,
        }
    }

    /// Why the board last started, reported in every hello reply.
    pub fn set_reset_cause(&mut self, cause: ResetCause) {
        self.reset_cause = cause;
    }

    /// The session state.
    pub fn session(&self) -> Session {
        self.session
    }

    /// Closes the session (no hello yet) and the stream of events and telemetry, and drops
    /// a partly received frame.
    pub fn close(&mut self, outbox: &mut Outbox) {
        self.session = Session::Closed;
        self.decoder.reset();
        outbox.set_open(false);
    }

    /// Feeds received bytes until a message decodes; returns it and the bytes after it.
    pub fn receive<'a>(&mut self, mut input: &'a [u8]) -> Option<(HostToDevice, &'a [u8])> {
        loop {
            match self.decoder.feed(input) {
                Feed::Consumed => return None,
                Feed::Error { rest, .. } => input = rest,
                Feed::Message { message, rest } => return Some((message, rest)),
            }
        }
    }

    /// Passes a decoded request through the handshake gate, answering what it handles.
    pub fn admit(&mut self, request: HostToDevice, outbox: &mut Outbox) -> Admission {
        let request_id = request.request_id;
        match request.command {
            Command::Hello {
                protocol_version,
                schema_id,
            } => {
                let remote = Identity {
                    protocol_version,
                    schema_id,
                };
                let accepted = handshake::check(Identity::LOCAL, remote).is_ok();
                self.session = if accepted {
                    Session::Open
                } else {
                    Session::Refused
                };
                outbox.set_open(accepted);
                outbox.answer(Answer::HelloReply {
                    request_id,
                    accepted,
                    board: self.board,
                    reset_cause: self.reset_cause,
                });
                Admission::Hello { accepted }
            }
            command => match self.session {
                Session::Open => Admission::Command {
                    request_id,
                    command,
                },
                _ if command == Command::Heartbeat => Admission::Handled,
                closed => {
                    let reason = if closed == Session::Refused {
                        NackReason::VersionMismatch
                    } else {
                        NackReason::NotConnected
                    };
                    outbox.answer(Answer::Nack { request_id, reason });
                    Admission::Handled
                }
            },
        }
    }

    /// The link counters for telemetry.
    pub fn counters(&self, outbox: &Outbox) -> LinkCounters {
        let stats = self.decoder.stats();
        LinkCounters {
            rx_frames: stats.frames,
            rx_errors: stats.rx_errors(),
            tx_dropped: outbox.dropped().min(u16::MAX as u32) as u16,
        }
    }
}
