//! Telemetry on change and telemetry paced by the link: a state change shows in a telemetry
//! frame queued in the tick of the change, whatever the period, on the wire ahead of the
//! answers to that tick's requests; over a slow line the stream fills the line without
//! losing a frame, and answers and events still go through.

mod common;

use common::{CAL, Rig, Si, hold, ramp, ramp_pressure};
use kneexo_firmware::{Board, Controller, DEFAULT_CONFIG, run_tick};
use kneexo_protocol::decoder::{Decoder, Feed};
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::{
    Actuators, Board as BoardKind, Command, DeviceMessage, DeviceToHost, EventKind, HostToDevice,
    Mode, NackReason, Phase, Telemetry, frame,
};

/// Connected with the telemetry period set to `period_ms`.
fn connected_with_period(period_ms: u16) -> Rig {
    let mut rig = Rig::connected();
    let mut config = DEFAULT_CONFIG;
    config.telemetry_period_ms = period_ms;
    rig.ok(Command::Configure(config));
    rig
}

/// The telemetry frames received, with the time of each.
fn telemetry_times(rig: &Rig) -> Vec<u64> {
    rig.telemetry().iter().map(|t| t.time_us).collect()
}

/// What one tick sent, in wire order.
fn tick_output(rig: &mut Rig) -> Vec<DeviceToHost> {
    rig.inbox.clear();
    rig.tick();
    rig.inbox.clone()
}

/// A message as one letter (T telemetry, E event, H hello reply, A ack, N nack, P pong,
/// C configuration, K calibration) and,
/// for an answer, the request id.
fn shape(m: &DeviceToHost) -> (char, Option<u16>) {
    match m.message {
        DeviceMessage::Telemetry(_) => ('T', None),
        DeviceMessage::Event(_) => ('E', None),
        DeviceMessage::HelloReply(r) => ('H', Some(r.request_id)),
        DeviceMessage::Ack { request_id } => ('A', Some(request_id)),
        DeviceMessage::Nack { request_id, .. } => ('N', Some(request_id)),
        DeviceMessage::Pong { request_id, .. } => ('P', Some(request_id)),
        DeviceMessage::Config { request_id, .. } => ('C', Some(request_id)),
        DeviceMessage::Calibration { request_id, .. } => ('K', Some(request_id)),
    }
}

fn shapes(got: &[DeviceToHost]) -> Vec<(char, Option<u16>)> {
    got.iter().map(shape).collect()
}

fn gapless(got: &[DeviceToHost]) -> bool {
    got.windows(2).all(|w| w[1].seq == w[0].seq.wrapping_add(1))
}

/// Connected, bench mode, armed, telemetry every `period_ms`, settled.
fn bench_armed(period_ms: u16) -> Rig {
    let mut rig = connected_with_period(period_ms);
    rig.ok(Command::SetMode(Mode::Bench));
    rig.ok(Command::Arm);
    hold(&mut rig, 300);
    rig
}

#[test]
fn a_bench_valve_command_shows_in_telemetry_queued_in_the_tick_that_acks_it() {
    let mut rig = connected_with_period(1_000);
    rig.ok(Command::SetMode(Mode::Bench));
    rig.ok(Command::Arm);
    hold(&mut rig, 300);
    for bits in [0b0000_0101u8, 0b0000_1010, 0] {
        let word = Actuators::from_bits(bits).unwrap();
        rig.inbox.clear();
        let id = rig.send(Command::Bench { actuators: word });
        rig.tick();
        let acked_at = rig.now_us();
        assert!(matches!(rig.answer(id), Some(DeviceMessage::Ack { .. })));
        assert_eq!(rig.board.driven(), word, "driven in the tick that acks");
        let t = rig.telemetry();
        assert_eq!(t.len(), 1, "one frame in that tick");
        assert_eq!((t[0].actuators, t[0].time_us), (word, acked_at));
        // The change restarted the period: the next frame is one period later.
        rig.inbox.clear();
        hold(&mut rig, 1_000);
        assert_eq!(telemetry_times(&rig), [acked_at + 1_000_000]);
    }
}

#[test]
fn every_phase_transition_of_the_assisted_cycle_shows_in_telemetry_of_its_tick() {
    let mut rig = connected_with_period(1_000);
    rig.ok(Command::SetMode(Mode::Assisted));
    rig.ok(Command::Arm);
    rig.until(1_200, |r| r.phases() == [Phase::Charging; 2]);
    ramp_pressure(&mut rig, 3.22, 500);
    ramp(&mut rig, 0.0, 1_500);
    hold(&mut rig, 300);
    ramp(&mut rig, 100.0, 1_500);
    hold(&mut rig, 1_000);
    assert_eq!(rig.phases(), [Phase::Holding; 2]);

    let mut transitions = 0;
    for message in &rig.inbox {
        let DeviceMessage::Event(event) = message.message else {
            continue;
        };
        let EventKind::PhaseChanged { leg, to, .. } = event.kind else {
            continue;
        };
        transitions += 1;
        let shown = rig
            .telemetry()
            .into_iter()
            .find(|t| t.time_us == event.time_us)
            .unwrap_or_else(|| panic!("no telemetry at {} µs ({leg:?} → {to:?})", event.time_us));
        assert_eq!(shown.legs[leg.index()].phase, to, "at {} µs", event.time_us);
    }
    // Safe → ReleaseAll → Charging → Charged → Torque → Damper → AirReturn → Holding, per leg.
    assert_eq!(transitions, 14);
    // With a 1 s period, these frames are nearly all there is.
    assert!(rig.telemetry().len() < 30, "{}", rig.telemetry().len());
}

#[test]
fn arming_a_fault_its_clearing_and_a_mode_change_each_show_in_telemetry_of_their_tick() {
    let mut rig = connected_with_period(1_000);
    hold(&mut rig, 100);
    let step = |rig: &mut Rig, command: Command, check: &dyn Fn(&Telemetry) -> bool| {
        rig.inbox.clear();
        rig.request(command);
        let t = rig.telemetry();
        assert_eq!(t.len(), 1, "{command:?}: one frame in its tick");
        assert_eq!(t[0].time_us, rig.now_us());
        assert!(check(&t[0]), "{command:?}: {:?}", t[0]);
        hold(rig, 20);
    };
    step(&mut rig, Command::SetMode(Mode::Bench), &|t| {
        t.mode == Mode::Bench
    });
    step(&mut rig, Command::Arm, &|t| t.armed);
    step(&mut rig, Command::EmergencyStop, &|t| {
        !t.armed && t.faults.contains(kneexo_protocol::Fault::EmergencyStop)
    });
    step(&mut rig, Command::ClearFault, &|t| t.faults.is_empty());
    step(&mut rig, Command::SetMode(Mode::Assisted), &|t| {
        t.mode == Mode::Assisted
    });
    // A supervisor fault found in a step: the sensor fails, the frame of that tick shows it.
    rig.ok(Command::Arm);
    hold(&mut rig, 20);
    rig.inbox.clear();
    let mut sample = rig.si.sample();
    sample.pressure_adc = kneexo_firmware::measure::READ_FAILED;
    rig.set_raw(sample);
    rig.tick();
    let t = rig.telemetry();
    assert_eq!(t.len(), 1);
    assert!(!t[0].faults.is_empty() && !t[0].armed && t[0].actuators.is_safe());
    assert_eq!(t[0].time_us, rig.now_us());
}

/// A board on a serial line of `baud` (8N1): each tick the UART takes what the line sends
/// in one millisecond, the fraction carried over while the line stays busy.
struct Line {
    now_us: u64,
    sample: SensorSample,
    rx: Vec<u8>,
    /// Bytes the line sends per tick, in thousandths.
    rate_milli: u64,
    credit_milli: u64,
    /// Bytes put on the line in the current tick.
    sent: usize,
    wire: Vec<u8>,
}

impl Board for Line {
    const KIND: BoardKind = BoardKind::HostSimulator;
    fn wait_tick(&mut self) {
        self.now_us += 1_000;
        // Unused capacity of an idle line is gone; a busy line carries its fraction over.
        self.credit_milli = self.credit_milli.min(999) + self.rate_milli;
        self.sent = 0;
    }
    fn now_us(&mut self) -> u64 {
        self.now_us
    }
    fn read_sensors(&mut self) -> SensorSample {
        self.sample
    }
    fn drive(&mut self, _: Actuators) {}
    fn receive(&mut self, buf: &mut [u8]) -> usize {
        let n = buf.len().min(self.rx.len());
        buf[..n].copy_from_slice(&self.rx[..n]);
        self.rx.drain(..n);
        n
    }
    fn transmit(&mut self, bytes: &[u8]) -> usize {
        let n = bytes.len().min((self.credit_milli / 1_000) as usize);
        self.credit_milli -= n as u64 * 1_000;
        self.sent += n;
        self.wire.extend_from_slice(&bytes[..n]);
        n
    }
}

/// The host on the far end of a [`Line`]: what arrived, when.
struct Host {
    board: Line,
    ctl: Controller,
    decoder: Decoder<DeviceToHost>,
    /// Every message with the time of the tick its last byte went on the line.
    inbox: Vec<(u64, DeviceToHost)>,
    next_id: u16,
}

impl Host {
    fn new(baud: u64) -> Host {
        Host {
            board: Line {
                now_us: 0,
                sample: Si::SEATED_AMBIENT.sample(),
                rx: Vec::new(),
                rate_milli: baud / 10,
                credit_milli: 0,
                sent: 0,
                wire: Vec::new(),
            },
            ctl: Controller::new(
                Line::KIND,
                CAL,
                kneexo_protocol::StoredCalibration::Valid(
                    kneexo_protocol::CalibrationRecord::NOMINAL,
                ),
            ),
            decoder: Decoder::new(),
            inbox: Vec::new(),
            next_id: 1,
        }
    }

    fn send(&mut self, command: Command) -> u16 {
        let request_id = self.next_id;
        self.next_id += 1;
        let mut buf = [0u8; frame::MAX_FRAME_LEN];
        let n = frame::encode(
            &HostToDevice {
                request_id,
                command,
            },
            &mut buf,
        )
        .unwrap();
        self.board.rx.extend_from_slice(&buf[..n]);
        request_id
    }

    /// One tick, with a heartbeat every 50 ms; returns the bytes the line took.
    fn tick(&mut self) -> usize {
        if self.board.now_us.is_multiple_of(50_000) {
            self.send(Command::Heartbeat);
        }
        self.board.wait_tick();
        run_tick(&mut self.board, &mut self.ctl);
        let wire = std::mem::take(&mut self.board.wire);
        let mut input = wire.as_slice();
        loop {
            match self.decoder.feed(input) {
                Feed::Consumed => break,
                Feed::Message { message, rest } => {
                    self.inbox.push((self.board.now_us, message));
                    input = rest;
                }
                Feed::Error { error, .. } => panic!("bad frame on the line: {error:?}"),
            }
        }
        self.board.sent
    }

    fn answer(&self, id: u16) -> Option<(u64, DeviceMessage)> {
        self.inbox
            .iter()
            .find(|(_, m)| m.message.request_id() == Some(id))
            .map(|&(t, m)| (t, m.message))
    }

    /// Sends `command` and ticks until it is acknowledged (within `max_ms`).
    fn ok(&mut self, command: Command, max_ms: u32) {
        let id = self.send(command);
        for _ in 0..max_ms {
            self.tick();
            if let Some((_, answer)) = self.answer(id) {
                assert!(
                    matches!(
                        answer,
                        DeviceMessage::Ack { .. } | DeviceMessage::HelloReply(_)
                    ),
                    "{command:?}: {answer:?}"
                );
                return;
            }
        }
        panic!("{command:?} not answered within {max_ms} ms");
    }

    fn telemetry(&self) -> Vec<(u64, Telemetry)> {
        self.inbox
            .iter()
            .filter_map(|&(t, m)| match m.message {
                DeviceMessage::Telemetry(v) => Some((t, v)),
                _ => None,
            })
            .collect()
    }

    /// Connected, telemetry every `period_ms`.
    fn connected(baud: u64, period_ms: u16) -> Host {
        let mut host = Host::new(baud);
        host.ok(
            Command::Hello {
                protocol_version: Identity::LOCAL.protocol_version,
                schema_id: Identity::LOCAL.schema_id,
            },
            200,
        );
        let mut config = DEFAULT_CONFIG;
        config.telemetry_period_ms = period_ms;
        host.ok(Command::Configure(config), 200);
        host
    }
}

/// What a run streaming flat out over a line showed.
struct Streamed {
    share: f64,
    frames: usize,
    worst_age_us: u64,
}

/// Telemetry at period 1 ms over `baud` for `seconds`, with a ping every 100 ms and a mode
/// change (an event and an answer) every 500 ms; asserts that nothing is lost.
fn stream(baud: u64, seconds: u32) -> Streamed {
    let mut host = Host::connected(baud, 1);
    // Settle: the stream fills the ring.
    for _ in 0..200 {
        host.tick();
    }
    host.inbox.clear();
    let (mut bytes, mut pings, mut modes) = (0usize, Vec::new(), Vec::new());
    let ticks = seconds * 1_000;
    for i in 0..ticks {
        if i % 100 == 0 {
            pings.push(host.send(Command::Ping { nonce: i }));
        }
        if i % 500 == 250 {
            let mode = if i % 1_000 == 250 {
                Mode::Bench
            } else {
                Mode::Unassisted
            };
            modes.push((host.send(Command::SetMode(mode)), mode));
        }
        bytes += host.tick();
    }
    // Let the last answers through.
    for _ in 0..500 {
        host.tick();
    }

    let seqs: Vec<u16> = host.inbox.iter().map(|(_, m)| m.seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0].wrapping_add(1)),
        "a gap in seq"
    );
    let telemetry = host.telemetry();
    assert_eq!(telemetry.last().unwrap().1.link.tx_dropped, 0);
    assert!(
        host.ctl.telemetry_deferred() > 0,
        "the link never held it back"
    );
    for id in pings {
        assert!(
            matches!(host.answer(id), Some((_, DeviceMessage::Pong { .. }))),
            "ping {id} not answered"
        );
    }
    for (id, mode) in modes {
        assert!(matches!(
            host.answer(id),
            Some((_, DeviceMessage::Ack { .. }))
        ));
        assert!(host.inbox.iter().any(|(_, m)| matches!(
            m.message,
            DeviceMessage::Event(e) if matches!(e.kind, EventKind::ModeChanged { to, .. } if to == mode)
        )));
    }
    let capacity = baud as f64 / 10.0 * ticks as f64 / 1_000.0;
    Streamed {
        share: bytes as f64 / capacity,
        frames: telemetry.len(),
        worst_age_us: telemetry
            .iter()
            .map(|(arrived, t)| arrived - t.time_us)
            .max()
            .unwrap(),
    }
}

#[test]
fn at_115200_baud_the_stream_fills_the_line_without_loss_and_stays_fresh() {
    let s = stream(115_200, 4);
    assert!(s.share >= 0.9, "line used {:.1} %", 100.0 * s.share);
    // ≈ 41-byte frames filling 11.52 bytes/ms: ≈ 280 a second.
    assert!(s.frames > 4 * 250, "{} frames", s.frames);
    // A frame waits behind less than TELEMETRY_BACKLOG bytes and then takes its own time
    // on the wire: (48 + 48) / 11.52 bytes/ms ≈ 8.3 ms, plus a tick.
    assert!(s.worst_age_us <= 10_000, "{} µs", s.worst_age_us);
}

#[test]
fn at_9600_baud_the_stream_fills_the_line_without_loss_and_stays_fresh() {
    let s = stream(9_600, 4);
    assert!(s.share >= 0.9, "line used {:.1} %", 100.0 * s.share);
    assert!(s.frames > 4 * 15, "{} frames", s.frames);
    // (48 + 48) / 0.96 bytes/ms = 100 ms, plus a ping's and an event's frame ahead.
    assert!(s.worst_age_us <= 150_000, "{} µs", s.worst_age_us);
}

#[test]
fn a_change_the_ring_has_no_room_for_goes_out_as_soon_as_there_is() {
    let mut host = Host::connected(9_600, 1_000);
    host.ok(Command::SetMode(Mode::Bench), 500);
    host.ok(Command::Arm, 500);
    for _ in 0..500 {
        host.tick();
    }
    // A burst of pings fills the ring well past the telemetry backlog, then a valve command.
    for nonce in 0..8 {
        host.send(Command::Ping { nonce });
    }
    let word = Actuators::from_bits(0b0000_0101).unwrap();
    let id = host.send(Command::Bench { actuators: word });
    host.inbox.clear();
    let deferred = host.ctl.telemetry_deferred();
    let mut changed_at = None;
    for _ in 0..1_000 {
        host.tick();
        if changed_at.is_none() && host.ctl.actuators() == word {
            changed_at = Some(host.board.now_us);
        }
        if host.telemetry().iter().any(|(_, t)| t.actuators == word) {
            break;
        }
    }
    let changed_at = changed_at.expect("the valve command was carried out");
    let (_, shown) = host
        .telemetry()
        .into_iter()
        .find(|(_, t)| t.actuators == word)
        .expect("telemetry showing the valve");
    // Eight pongs and the ack (≈ 100 bytes) at 0.96 bytes/ms: it went out once the ring had
    // drained below the backlog, long before the 1 s period would have sent it.
    assert!(shown.time_us > changed_at, "deferred, then sent");
    assert!(
        shown.time_us - changed_at < 150_000,
        "{} µs",
        shown.time_us - changed_at
    );
    assert!(
        host.ctl.telemetry_deferred() > deferred,
        "the change had to wait"
    );
    assert!(matches!(
        host.answer(id),
        Some((_, DeviceMessage::Ack { .. }))
    ));
    assert_eq!(shown.link.tx_dropped, 0);
}

#[test]
fn in_the_tick_of_a_bench_valve_command_its_telemetry_goes_out_before_its_ack() {
    for period_ms in [1_000, 10] {
        let mut rig = bench_armed(period_ms);
        for bits in [0b0000_0101u8, 0b0000_1010, 0] {
            let word = Actuators::from_bits(bits).unwrap();
            let id = rig.send(Command::Bench { actuators: word });
            let got = tick_output(&mut rig);
            assert_eq!(
                shapes(&got),
                [('T', None), ('A', Some(id))],
                "{period_ms} ms"
            );
            let DeviceMessage::Telemetry(t) = got[0].message else {
                unreachable!()
            };
            assert_eq!((t.actuators, t.time_us), (word, rig.now_us()));
            assert_eq!(got[1].seq, got[0].seq.wrapping_add(1), "consecutive seq");
            hold(&mut rig, 7);
        }
    }
}

#[test]
fn a_tick_with_several_requests_answers_them_all_in_order_after_its_telemetry() {
    let mut rig = bench_armed(1_000);
    let word = Actuators::from_bits(0b0000_0110).unwrap();
    let ping = rig.send(Command::Ping { nonce: 1 });
    let bench = rig.send(Command::Bench { actuators: word });
    let refused = rig.send(Command::SetMode(Mode::Assisted));
    let ping2 = rig.send(Command::Ping { nonce: 2 });
    let got = tick_output(&mut rig);
    assert_eq!(
        shapes(&got),
        [
            ('T', None),
            ('P', Some(ping)),
            ('A', Some(bench)),
            ('N', Some(refused)),
            ('P', Some(ping2)),
        ]
    );
    assert!(gapless(&got), "{got:?}");
    assert!(matches!(got[0].message, DeviceMessage::Telemetry(t) if t.actuators == word));
    assert!(matches!(
        got[3].message,
        DeviceMessage::Nack {
            reason: NackReason::NotDisarmed,
            ..
        }
    ));
    assert!(matches!(
        got[4].message,
        DeviceMessage::Pong { nonce: 2, .. }
    ));
}

#[test]
fn answers_go_out_in_their_tick_with_or_without_telemetry_in_it() {
    let mut rig = connected_with_period(3);
    hold(&mut rig, 20);
    let (mut with, mut without) = (0, 0);
    for nonce in 0..30 {
        let id = rig.send(Command::Ping { nonce });
        let got = tick_output(&mut rig);
        let s = shapes(&got);
        let pong = s.iter().position(|&x| x == ('P', Some(id)));
        let pong = pong.unwrap_or_else(|| panic!("ping {nonce} not answered in its tick: {s:?}"));
        assert_eq!(s.iter().filter(|x| x.1.is_some()).count(), 1, "{s:?}");
        match s.iter().position(|x| x.0 == 'T') {
            Some(t) => {
                with += 1;
                assert!(t < pong, "the tick's telemetry goes first: {s:?}");
            }
            None => without += 1,
        }
        assert!(gapless(&got));
    }
    // A 3 ms period over 30 ticks with nothing changing: every third tick.
    assert_eq!(
        (with, without),
        (10, 20),
        "{with} with telemetry, {without} without"
    );
}

#[test]
fn more_requests_in_one_tick_than_the_hold_takes_are_all_answered_in_order() {
    use kneexo_firmware::outbox::MAX_HELD_ANSWERS;
    // The driver loop hands the core at most 64 bytes a tick, too few to overflow the hold;
    // a caller of `handle_rx` may hand it more.
    let mut rig = bench_armed(1_000);
    let n = MAX_HELD_ANSWERS as u32 + 4;
    let mut bytes = Vec::new();
    let mut push = |request_id: u16, command: Command| {
        let mut buf = [0u8; frame::MAX_FRAME_LEN];
        let len = frame::encode(
            &HostToDevice {
                request_id,
                command,
            },
            &mut buf,
        )
        .unwrap();
        bytes.extend_from_slice(&buf[..len]);
    };
    for nonce in 0..n {
        push(1_000 + nonce as u16, Command::Ping { nonce });
    }
    // Last, a bench pump: its `PumpChanged` comes in the step, ahead of the held answers.
    push(
        2_000,
        Command::Bench {
            actuators: Actuators::SAFE.with_pump(true),
        },
    );
    rig.board.wait_tick();
    let now = rig.now_us();
    rig.ctl.handle_rx(now, &bytes);
    let sample = rig.si.sample();
    rig.ctl.step(now, &sample);
    let mut wire = Vec::new();
    while !rig.ctl.pending_tx().is_empty() {
        let chunk = rig.ctl.pending_tx().to_vec();
        rig.ctl.consume_tx(chunk.len());
        wire.extend(chunk);
    }
    let mut decoder = Decoder::<DeviceToHost>::new();
    let mut got = Vec::new();
    let mut input = wire.as_slice();
    while let Feed::Message { message, rest } = decoder.feed(input) {
        got.push(message);
        input = rest;
    }
    let answered: Vec<u16> = got.iter().filter_map(|m| shape(m).1).collect();
    let mut expected: Vec<u16> = (0..n).map(|i| 1_000 + i as u16).collect();
    expected.push(2_000);
    assert_eq!(answered, expected, "each once, in request order");
    assert!(gapless(&got), "{:?}", shapes(&got));
    let pump = got
        .iter()
        .position(|m| {
            matches!(m.message, DeviceMessage::Event(e)
                if matches!(e.kind, EventKind::PumpChanged { on: true, .. }))
        })
        .expect("the pump went on");
    assert_eq!(shape(got.last().unwrap()), ('A', Some(2_000)));
    assert!(
        pump < got.len() - 1,
        "the step's event goes ahead of the held ack"
    );
    // Nothing dropped, and the deferred telemetry follows in the next tick.
    hold(&mut rig, 3);
    let t = rig.last_telemetry();
    assert!(t.actuators.pump());
    assert_eq!(t.link.tx_dropped, 0);
}

#[test]
fn a_hello_is_answered_after_its_tick_s_events_and_the_session_s_first_telemetry() {
    use kneexo_protocol::handshake::Identity;
    let hello = Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    };
    let mut rig = Rig::new();
    hold(&mut rig, 5);
    let id = rig.send(hello);
    let got = tick_output(&mut rig);
    assert_eq!(shapes(&got), [('T', None), ('H', Some(id))]);
    assert!(matches!(got[1].message, DeviceMessage::HelloReply(r) if r.accepted));
    assert!(gapless(&got));

    // In an armed session: a new hello between two pings disarms (events at once), and the
    // answers follow the tick's events and telemetry in request order. (Here the telemetry
    // frame waits a tick: three events and three answers leave no room for it and
    // `EVENT_RESERVE`, as before; it shows the disarm in the next tick.)
    let mut rig = bench_armed(1_000);
    let ping = rig.send(Command::Ping { nonce: 1 });
    let id = rig.send(hello);
    let ping2 = rig.send(Command::Ping { nonce: 2 });
    let got = tick_output(&mut rig);
    let s = shapes(&got);
    let answers = s.iter().position(|x| x.1.is_some()).unwrap();
    assert!(
        s[..answers].iter().all(|x| matches!(x.0, 'E' | 'T')) && answers >= 3,
        "{s:?}"
    );
    assert_eq!(
        s[answers..],
        [('P', Some(ping)), ('H', Some(id)), ('P', Some(ping2))]
    );
    assert!(gapless(&got));
    assert!(!rig.ctl.armed());
    let got = tick_output(&mut rig);
    assert!(matches!(got[..], [m] if matches!(m.message, DeviceMessage::Telemetry(t) if !t.armed)));
    // A mismatched hello closes the stream at once: its tick has no telemetry, only answers.
    let bad = rig.send(Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version + 1,
        schema_id: Identity::LOCAL.schema_id,
    });
    let ping3 = rig.send(Command::Ping { nonce: 3 });
    let got = tick_output(&mut rig);
    assert_eq!(shapes(&got), [('H', Some(bad)), ('N', Some(ping3))]);
    hold(&mut rig, 50);
    assert!(rig.telemetry().is_empty());
}

/// Before a hello no telemetry is due, so none is counted as deferred: the counter means
/// "a frame waited for room on the link", which a link without a session never owes.
#[test]
fn without_a_session_no_telemetry_is_due_or_deferred() {
    let mut rig = Rig::new();
    rig.ticks(2_000);
    assert!(rig.telemetry().is_empty());
    assert_eq!(rig.ctl.telemetry_deferred(), 0);
    // The same rig once connected: due every 10 ms, sent, still none deferred.
    let reply = rig.request(Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    });
    assert!(matches!(reply, DeviceMessage::HelloReply(r) if r.accepted));
    rig.ticks(100);
    assert!(rig.telemetry().len() >= 10);
    assert_eq!(rig.ctl.telemetry_deferred(), 0);
}
