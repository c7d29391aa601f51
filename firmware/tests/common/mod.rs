//! Test rig: a [`Controller`] on a [`HostBoard`], spoken to through protocol bytes, with
//! helpers to set the sensors in SI units and to read the device's answers and events.
#![allow(dead_code)]

use kneexo_firmware::board::MAX_RX_PER_TICK;
use kneexo_firmware::{Board, Controller, DEFAULT_CONFIG, HostBoard, run_tick, transmit_pending};
use kneexo_protocol::decoder::{Decoder, Feed};
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::units;
use kneexo_protocol::{
    Actuators, Cause, Command, DeviceMessage, DeviceToHost, EventKind, HostToDevice, Leg, Mode,
    NackReason, Phase, Telemetry, frame,
};

pub const CAL: SensorCalibration = SensorCalibration::DEFAULT;

/// Knee angles, manifold pressure and cylinder forces in display units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Si {
    pub angle_deg: [f32; 2],
    pub pressure_bar_gauge: f32,
    pub force_n: [f32; 2],
}

impl Si {
    pub const SEATED_AMBIENT: Si = Si {
        angle_deg: [100.0; 2],
        pressure_bar_gauge: 0.0,
        force_n: [0.0; 2],
    };

    pub fn sample(&self) -> SensorSample {
        SensorSample {
            angle_counts: self
                .angle_deg
                .map(|d| CAL.counts_from_angle_rad(d.to_radians())),
            pressure_adc: CAL
                .adc_from_pressure_pa(units::pa_from_bar_gauge_f32(self.pressure_bar_gauge)),
            force_adc: self.force_n.map(|f| CAL.adc_from_force_n(f)),
        }
    }
}

pub struct Rig {
    pub board: HostBoard,
    pub ctl: Controller,
    decoder: Decoder<DeviceToHost>,
    /// Every device message received, in order.
    pub inbox: Vec<DeviceToHost>,
    next_id: u16,
    /// Send a heartbeat every 50 ms of device time.
    pub keepalive: bool,
    last_sent_us: u64,
    /// Valid request frames queued so far.
    pub frames_sent: u64,
    pub si: Si,
    /// Every byte the device sent, in order.
    pub wire: Vec<u8>,
    /// Deferred framing: at most this many `frame_pending` calls after each tick; `None`
    /// frames in the step.
    pub frames_per_tick: Option<usize>,
    /// Framing a piece at a time (`Controller::frame_piece`): `frames_per_tick` counts
    /// pieces, and what is framed is sent after each piece.
    pub in_pieces: bool,
    /// The split receive path (`Controller::decode_rx`, `prepare_decoded`, `carry_out`)
    /// instead of `handle_rx`, everything decoded and derived before the tick.
    pub split_receive: bool,
    /// Pieces framed in pieces that `Controller::next_piece_converts` named as converting.
    pub converting_pieces: u64,
}

impl Default for Rig {
    fn default() -> Self {
        Self::new()
    }
}

impl Rig {
    /// Booted, seated at ambient pressure, no session.
    pub fn new() -> Rig {
        let mut rig = Rig {
            board: HostBoard::new(),
            ctl: Controller::new(
                HostBoard::KIND,
                CAL,
                kneexo_protocol::StoredCalibration::Valid(
                    kneexo_protocol::CalibrationRecord::NOMINAL,
                ),
            ),
            decoder: Decoder::new(),
            inbox: Vec::new(),
            next_id: 1,
            keepalive: true,
            last_sent_us: 0,
            frames_sent: 0,
            si: Si::SEATED_AMBIENT,
            wire: Vec::new(),
            frames_per_tick: None,
            in_pieces: false,
            split_receive: false,
            converting_pieces: 0,
        };
        rig.set(Si::SEATED_AMBIENT);
        rig
    }

    /// Connected (hello accepted), telemetry on, events so far dropped.
    pub fn connected() -> Rig {
        let mut rig = Rig::new();
        rig.ticks(5);
        let reply = rig.request(Command::Hello {
            protocol_version: Identity::LOCAL.protocol_version,
            schema_id: Identity::LOCAL.schema_id,
        });
        assert!(matches!(reply, DeviceMessage::HelloReply(r) if r.accepted));
        rig.inbox.clear();
        rig
    }

    /// Connected, in `mode`, armed.
    pub fn armed(mode: Mode) -> Rig {
        let mut rig = Rig::connected();
        rig.ok(Command::SetMode(mode));
        rig.ok(Command::Arm);
        rig
    }

    /// Deferred framing from now on, at most `per_tick` messages framed after each tick
    /// (`usize::MAX`: until nothing is queued).
    pub fn defer_framing(&mut self, per_tick: usize) {
        self.ctl.set_deferred_framing(true);
        self.frames_per_tick = Some(per_tick);
    }

    /// Deferred framing a piece at a time, at most `per_tick` pieces after each tick, what
    /// is complete sent after each piece (`usize::MAX`: until nothing is queued).
    pub fn defer_framing_in_pieces(&mut self, per_tick: usize) {
        self.defer_framing(per_tick);
        self.in_pieces = true;
    }

    pub fn now_us(&self) -> u64 {
        self.board.time_us()
    }

    pub fn set(&mut self, si: Si) {
        self.si = si;
        self.board.set_sample(si.sample());
    }

    pub fn set_raw(&mut self, sample: SensorSample) {
        self.board.set_sample(sample);
    }

    pub fn set_pressure(&mut self, bar_gauge: f32) {
        let mut si = self.si;
        si.pressure_bar_gauge = bar_gauge;
        self.set(si);
    }

    pub fn set_angles(&mut self, deg: f32) {
        let mut si = self.si;
        si.angle_deg = [deg; 2];
        self.set(si);
    }

    /// Queues a request; returns its id.
    pub fn send(&mut self, command: Command) -> u16 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        let mut buf = [0u8; frame::MAX_FRAME_LEN];
        let n = frame::encode(
            &kneexo_protocol::HostToDevice {
                request_id: id,
                command,
            },
            &mut buf,
        )
        .unwrap();
        self.push_bytes(&buf[..n]);
        self.frames_sent += 1;
        id
    }

    pub fn push_bytes(&mut self, bytes: &[u8]) {
        assert_eq!(self.board.push_rx(bytes), bytes.len());
        self.last_sent_us = self.now_us();
    }

    /// One control tick, then the device's bytes decoded into the inbox.
    pub fn tick(&mut self) -> Actuators {
        if self.keepalive && self.now_us() >= self.last_sent_us + 50_000 {
            self.send(Command::Heartbeat);
        }
        self.board.wait_tick();
        if self.split_receive {
            self.split_tick();
        } else {
            run_tick(&mut self.board, &mut self.ctl);
        }
        if let Some(per_tick) = self.frames_per_tick {
            for _ in 0..per_tick {
                if self.in_pieces {
                    self.converting_pieces += u64::from(self.ctl.next_piece_converts());
                    if !self.ctl.frame_piece() {
                        break;
                    }
                    transmit_pending(&mut self.board, &mut self.ctl);
                } else if !self.ctl.frame_pending() {
                    break;
                }
            }
            transmit_pending(&mut self.board, &mut self.ctl);
        }
        let mut buf = [0u8; 1024];
        let n = self.board.take_tx(&mut buf);
        self.wire.extend_from_slice(&buf[..n]);
        let mut input = &buf[..n];
        loop {
            match self.decoder.feed(input) {
                Feed::Consumed => break,
                Feed::Message { message, rest } => {
                    self.inbox.push(message);
                    input = rest;
                }
                Feed::Error { error, .. } => panic!("device sent a bad frame: {error:?}"),
            }
        }
        self.board.driven()
    }

    /// `run_tick` through the split receive path: the tick's bytes (as many as `run_tick`
    /// takes) decoded until the decoded queue is full, every `Configure` among them
    /// derived, and what was decoded carried out at the tick's time; again until the
    /// bytes are used up.
    fn split_tick(&mut self) {
        let now = self.board.now_us();
        let mut buf = [0u8; MAX_RX_PER_TICK];
        let n = self.board.receive(&mut buf);
        let mut input = &buf[..n];
        loop {
            loop {
                let used = self.ctl.decode_rx(input);
                input = &input[used..];
                if used == 0 || input.is_empty() {
                    break;
                }
            }
            while self.ctl.decoded_requests().count() > 0 {
                while self.ctl.stage_due().is_some() {
                    self.ctl.prepare_decoded();
                }
                self.ctl.carry_out(now);
            }
            if input.is_empty() {
                break;
            }
        }
        let sample = self.board.read_sensors();
        let actuators = self.ctl.step(now, &sample);
        self.board.drive(actuators);
        transmit_pending(&mut self.board, &mut self.ctl);
        self.ctl.record_step_time(0);
    }

    pub fn ticks(&mut self, n: u32) -> Actuators {
        let mut last = self.board.driven();
        for _ in 0..n {
            last = self.tick();
        }
        last
    }

    /// Ticks until `pred` holds, at most `max_ms`; panics otherwise.
    pub fn until(&mut self, max_ms: u32, mut pred: impl FnMut(&Rig) -> bool) {
        for _ in 0..max_ms {
            if pred(self) {
                return;
            }
            self.tick();
        }
        assert!(pred(self), "condition not reached within {max_ms} ms");
    }

    /// Sends a request, ticks once, returns its answer (under deferred framing, ticks on
    /// until it is framed, at most 100 ticks).
    pub fn request(&mut self, command: Command) -> DeviceMessage {
        let id = self.send(command);
        self.tick();
        if self.frames_per_tick.is_some() {
            for _ in 0..100 {
                if self.answer(id).is_some() {
                    break;
                }
                self.tick();
            }
        }
        self.answer(id)
            .unwrap_or_else(|| panic!("no answer to {command:?}"))
    }

    pub fn answer(&self, id: u16) -> Option<DeviceMessage> {
        self.inbox
            .iter()
            .map(|m| m.message)
            .find(|m| m.request_id() == Some(id))
    }

    /// Sends a request that must be acked.
    pub fn ok(&mut self, command: Command) {
        let answer = self.request(command);
        assert!(
            matches!(answer, DeviceMessage::Ack { .. }),
            "{command:?} answered {answer:?}"
        );
    }

    /// Sends a request that must be refused for `reason`.
    pub fn refused(&mut self, command: Command, reason: NackReason) {
        let answer = self.request(command);
        assert!(
            matches!(answer, DeviceMessage::Nack { reason: r, .. } if r == reason),
            "{command:?} answered {answer:?}, expected {reason:?}"
        );
    }

    /// The events received, in order.
    pub fn events(&self) -> Vec<EventKind> {
        self.inbox
            .iter()
            .filter_map(|m| match m.message {
                DeviceMessage::Event(e) => Some(e.kind),
                _ => None,
            })
            .collect()
    }

    /// The answers received (every message that carries a request id), in order.
    pub fn answers(&self) -> Vec<DeviceMessage> {
        self.inbox
            .iter()
            .filter(|m| m.message.request_id().is_some())
            .map(|m| m.message)
            .collect()
    }

    /// The phase changes of a leg received, as (from, to, cause).
    pub fn phase_changes(&self, leg: Leg) -> Vec<(Phase, Phase, Cause)> {
        self.events()
            .into_iter()
            .filter_map(|e| match e {
                EventKind::PhaseChanged {
                    leg: l,
                    from,
                    to,
                    cause,
                } if l == leg => Some((from, to, cause)),
                _ => None,
            })
            .collect()
    }

    pub fn telemetry(&self) -> Vec<Telemetry> {
        self.inbox
            .iter()
            .filter_map(|m| match m.message {
                DeviceMessage::Telemetry(t) => Some(t),
                _ => None,
            })
            .collect()
    }

    pub fn last_telemetry(&self) -> Telemetry {
        *self.telemetry().last().expect("no telemetry")
    }

    pub fn phases(&self) -> [Phase; 2] {
        [self.ctl.phase(Leg::Left), self.ctl.phase(Leg::Right)]
    }
}

/// Extension by `deg` over `ms` at constant speed from the current angle, one tick per ms.
pub fn ramp(rig: &mut Rig, to_deg: f32, ms: u32) {
    let from = rig.si.angle_deg[0];
    for i in 1..=ms {
        rig.set_angles(from + (to_deg - from) * i as f32 / ms as f32);
        rig.tick();
    }
}

/// Manifold pressure to `to_bar` (gauge) over `ms` at a constant rate, one tick per ms.
pub fn ramp_pressure(rig: &mut Rig, to_bar: f32, ms: u32) {
    let from = rig.si.pressure_bar_gauge;
    for i in 1..=ms {
        rig.set_pressure(from + (to_bar - from) * i as f32 / ms as f32);
        rig.tick();
    }
}

/// Holds the current sensors for `ms`.
pub fn hold(rig: &mut Rig, ms: u32) -> Actuators {
    rig.ticks(ms)
}

pub const HELLO: Command = Command::Hello {
    protocol_version: Identity::LOCAL.protocol_version,
    schema_id: Identity::LOCAL.schema_id,
};

/// A burst of requests in one tick's input, more than the answer hold takes.
pub fn burst(first_id: u16, n: u16) -> Vec<u8> {
    let mut bytes = Vec::new();
    for i in 0..n {
        let mut buf = [0u8; frame::MAX_FRAME_LEN];
        let len = frame::encode(
            &HostToDevice {
                request_id: first_id + i,
                command: Command::Ping { nonce: i as u32 },
            },
            &mut buf,
        )
        .unwrap();
        bytes.extend_from_slice(&buf[..len]);
    }
    bytes
}

/// Hello, configure (telemetry every tick), bench mode, arm, valve and pump commands,
/// pings, a burst, a refused command, an emergency stop and its clearing, a hello into an
/// armed session, assisted mode and a rise; ticks in between.
pub fn command_heavy(rig: &mut Rig) {
    let send_and_hold = |rig: &mut Rig, command: Command, ms: u32| {
        rig.send(command);
        hold(rig, ms);
    };
    hold(rig, 3);
    send_and_hold(rig, Command::Arm, 2);
    send_and_hold(rig, HELLO, 4);
    let mut config = DEFAULT_CONFIG;
    config.telemetry_period_ms = 1;
    send_and_hold(rig, Command::Configure(config), 3);
    send_and_hold(rig, Command::SetMode(Mode::Bench), 2);
    send_and_hold(rig, Command::Arm, 2);
    for i in 0..30u8 {
        let actuators = Actuators::from_bits(i & 0x1f)
            .unwrap()
            .with_pump(i % 3 == 0);
        send_and_hold(rig, Command::Bench { actuators }, 1 + u32::from(i % 4));
        send_and_hold(rig, Command::Ping { nonce: 1 << i }, 1);
    }
    let bytes = burst(5_000, 12);
    rig.push_bytes(&bytes);
    hold(rig, 20);
    send_and_hold(rig, Command::SetMode(Mode::Assisted), 2);
    send_and_hold(rig, Command::EmergencyStop, 3);
    send_and_hold(rig, Command::Arm, 2);
    send_and_hold(rig, Command::ClearFault, 3);
    send_and_hold(rig, Command::Disarm, 2);
    send_and_hold(rig, Command::SetMode(Mode::Assisted), 2);
    send_and_hold(rig, Command::Arm, 2);
    hold(rig, 1_200);
    send_and_hold(rig, HELLO, 3);
    send_and_hold(rig, Command::Arm, 1_500);
    config.telemetry_period_ms = 10;
    send_and_hold(rig, Command::Disarm, 2);
    send_and_hold(rig, Command::Configure(config), 2);
    send_and_hold(rig, Command::Arm, 3_000);
    ramp(rig, 0.0, 1_500);
    hold(rig, 500);
}
