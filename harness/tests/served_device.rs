//! The served exo's connection rules and its device's own accounting (SERVE.md, WIRE.md
//! §5): every new TCP client starts unconnected and a takeover closes the old client's
//! connection; a non-loopback address needs `allow_remote`; the device's step time on a
//! served line is the loop's lateness; input above the device's 64 bytes a tick is
//! counted. No timing is asserted: the machine may be loaded.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use kneexo_harness::serve::{Listen, ServeError, ServeOptions, Server};
use kneexo_harness::targets::line::{IDEAL_LINK, Impairments};
use kneexo_harness::targets::sim::Rig;
use kneexo_plant_sim::Params;
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::sim::{SimCommand, SimReply, SimRequest};
use kneexo_protocol::{
    Command, Decoder, DeviceMessage, DeviceToHost, Feed, HostToDevice, NackReason, frame,
};

fn options(device: Listen, control: Listen, allow_remote: bool) -> ServeOptions {
    ServeOptions {
        params: Params::default(),
        seed: 1,
        device,
        control,
        impairments: Impairments::default(),
        link_seed: 1,
        spin: Duration::from_micros(200),
        report_every: None,
        realtime: false,
        allow_remote,
    }
}

fn loopback() -> Listen {
    Listen::Tcp(SocketAddr::from(([127, 0, 0, 1], 0)))
}

fn hello() -> Command {
    Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    }
}

/// A bare TCP client of the device link.
struct Client {
    stream: TcpStream,
    decoder: Decoder<DeviceToHost>,
    got: Vec<DeviceToHost>,
    eof: bool,
}

impl Client {
    fn connect(target: &str) -> Client {
        let addr = target.strip_prefix("tcp:").unwrap();
        let stream = TcpStream::connect(addr).unwrap();
        stream.set_nodelay(true).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        Client {
            stream,
            decoder: Decoder::new(),
            got: Vec::new(),
            eof: false,
        }
    }

    fn send(&mut self, request_id: u16, command: Command) {
        let wire = frame::Frame::new(&HostToDevice {
            request_id,
            command,
        })
        .unwrap();
        // A shut-down connection may refuse the write: that is the end-of-file too.
        if self.stream.write_all(wire.as_bytes()).is_err() {
            self.eof = true;
        }
    }

    /// Reads for up to `s` seconds or until the server closes the connection.
    fn read_for(&mut self, s: f64) {
        let end = Instant::now() + Duration::from_secs_f64(s);
        let mut buf = [0u8; 4096];
        while Instant::now() < end && !self.eof {
            match self.stream.read(&mut buf) {
                Ok(0) => self.eof = true,
                Ok(n) => {
                    let mut input = &buf[..n];
                    loop {
                        match self.decoder.feed(input) {
                            Feed::Consumed => break,
                            Feed::Message { message, rest } => {
                                self.got.push(message);
                                input = rest;
                            }
                            Feed::Error { rest, .. } => input = rest,
                        }
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(_) => self.eof = true,
            }
        }
    }

    /// Waits up to 3 s for the answer to `request_id`.
    fn answer(&mut self, request_id: u16) -> Option<DeviceMessage> {
        for _ in 0..150 {
            if let Some(m) = self
                .got
                .iter()
                .find(|m| m.message.request_id() == Some(request_id))
            {
                return Some(m.message);
            }
            self.read_for(0.02);
        }
        None
    }
}

#[test]
fn a_second_tcp_client_takes_over_unconnected_and_the_first_reads_end_of_file() {
    let server = Server::bind(&options(loopback(), loopback(), false)).unwrap();
    let target = server.device_target();
    let handle = server.handle();
    let thread = std::thread::spawn(move || server.run().unwrap());

    let mut first = Client::connect(&target);
    first.read_for(0.1);
    first.send(1, hello());
    assert!(
        matches!(first.answer(1), Some(DeviceMessage::HelloReply(r)) if r.accepted),
        "the first client's hello"
    );
    first.send(2, Command::SetMode(kneexo_protocol::Mode::Bench));
    assert!(matches!(first.answer(2), Some(DeviceMessage::Ack { .. })));
    first.send(3, Command::Arm);
    assert!(matches!(first.answer(3), Some(DeviceMessage::Ack { .. })));

    let mut second = Client::connect(&target);
    second.read_for(0.2);
    first.read_for(0.5);
    assert!(first.eof, "the old client's connection is shut down");

    // The new connection starts unconnected: nothing but a hello is accepted.
    for (id, command) in [
        (10, Command::Ping { nonce: 7 }),
        (11, Command::EmergencyStop),
        (12, Command::Arm),
    ] {
        second.send(id, command);
        assert_eq!(
            second.answer(id),
            Some(DeviceMessage::Nack {
                request_id: id,
                reason: NackReason::NotConnected
            }),
            "{command:?}"
        );
    }
    second.send(13, hello());
    assert!(matches!(second.answer(13), Some(DeviceMessage::HelloReply(r)) if r.accepted));
    second.read_for(0.1);
    let last = second
        .got
        .iter()
        .rev()
        .find_map(|m| match m.message {
            DeviceMessage::Telemetry(t) => Some(t),
            _ => None,
        })
        .expect("telemetry after the hello");
    assert!(!last.armed, "the takeover disarmed the device");

    handle.stop();
    let report = thread.join().unwrap();
    assert_eq!(report.takeovers, 1, "{report}");
    assert!(report.clients >= 2, "{report}");
}

#[test]
fn a_non_loopback_address_needs_allow_remote() {
    let anywhere = Listen::Tcp(SocketAddr::from(([0, 0, 0, 0], 0)));
    match Server::bind(&options(anywhere, loopback(), false)) {
        Err(ServeError::NotLoopback { addr }) => assert!(addr.ip().is_unspecified()),
        Err(e) => panic!("refused for another reason: {e}"),
        Ok(_) => panic!("0.0.0.0 was bound without allow_remote"),
    }
    match Server::bind(&options(loopback(), anywhere, false)) {
        Err(ServeError::NotLoopback { .. }) => {}
        other => panic!("the control channel too: {:?}", other.err()),
    }
    let server = Server::bind(&options(anywhere, loopback(), true)).unwrap();
    assert!(server.device_target().starts_with("tcp:0.0.0.0:"));
}

fn rig_session(rig: &mut Rig, out: &mut Vec<u8>) {
    let wire = frame::Frame::new(&HostToDevice {
        request_id: 1,
        command: hello(),
    })
    .unwrap();
    rig.host_wrote(wire.as_bytes());
    for _ in 0..20 {
        rig.period(out).unwrap();
    }
}

fn telemetry(bytes: &[u8]) -> Vec<kneexo_protocol::Telemetry> {
    let mut decoder = Decoder::<DeviceToHost>::new();
    let mut input = bytes;
    let mut got = Vec::new();
    loop {
        match decoder.feed(input) {
            Feed::Consumed => return got,
            Feed::Message { message, rest } => {
                if let DeviceMessage::Telemetry(t) = message.message {
                    got.push(t);
                }
                input = rest;
            }
            Feed::Error { rest, .. } => input = rest,
        }
    }
}

#[test]
fn the_step_time_a_served_loop_passes_in_is_the_devices_step_time() {
    let mut rig = Rig::new(Params::default(), 1, IDEAL_LINK).unwrap();
    let mut out = Vec::new();
    rig_session(&mut rig, &mut out);
    // Ten periods each 300 µs late, then one 2.5 ms late (an overrun), then on time.
    for late_us in [300; 10].into_iter().chain([2_500]).chain([0; 30]) {
        rig.step_time(late_us);
        rig.period(&mut out).unwrap();
    }
    let t = telemetry(&out);
    let last = t.last().unwrap();
    assert_eq!(last.worst_step_us, 2_500);
    assert_eq!(last.overruns, 1);
    assert_eq!(last.mean_step_us, 0, "on time since the frames before");
    assert!(
        t.iter().any(|t| t.mean_step_us == 300),
        "a frame over the 300 µs periods: {:?}",
        t.iter().map(|t| t.mean_step_us).collect::<Vec<_>>()
    );
}

#[test]
fn input_faster_than_the_device_reads_is_counted_per_period() {
    // Unlimited line: a burst arrives at once, the device reads 64 bytes a tick.
    let mut rig = Rig::new(Params::default(), 1, IDEAL_LINK).unwrap();
    let mut out = Vec::new();
    rig_session(&mut rig, &mut out);
    let counters = |rig: &mut Rig| match rig.simulate(SimRequest {
        request_id: 5,
        command: SimCommand::GetLinkCounters,
    }) {
        SimReply::LinkCounters {
            input_waited_ticks, ..
        } => input_waited_ticks,
        other => panic!("{other:?}"),
    };
    assert_eq!(counters(&mut rig), 0, "a hello alone fits a tick");
    let heartbeat = frame::Frame::new(&HostToDevice {
        request_id: 2,
        command: Command::Heartbeat,
    })
    .unwrap();
    let burst: Vec<u8> = std::iter::repeat_n(heartbeat.as_bytes(), 100)
        .flatten()
        .copied()
        .collect();
    rig.host_wrote(&burst);
    for _ in 0..50 {
        rig.period(&mut out).unwrap();
    }
    // 100 frames of 8 bytes: 800 bytes, 64 a tick: 13 ticks to read, the first 12 of
    // which end with bytes still waiting.
    assert_eq!(burst.len(), 800);
    assert_eq!(counters(&mut rig), 12);
}

/// A client that leaves and the next that arrives at once (within the same period of the
/// served loop) are two connections: the second starts unconnected. Five times, so that
/// the arrival falls in the period of the first one's end-of-file at least once.
#[test]
fn a_client_arriving_right_after_another_left_starts_unconnected() {
    let server = Server::bind(&options(loopback(), Listen::Pty, false)).unwrap();
    let target = server.device_target();
    let handle = server.handle();
    let thread = std::thread::spawn(move || server.run().unwrap());
    let mut request_id = 1;
    for round in 0..5 {
        let mut client = Client::connect(&target);
        client.send(request_id, Command::Ping { nonce: round });
        assert!(
            matches!(
                client.answer(request_id),
                Some(DeviceMessage::Nack {
                    reason: NackReason::NotConnected,
                    ..
                })
            ),
            "round {round}: a request before the hello is refused"
        );
        request_id += 1;
        client.send(request_id, hello());
        client.read_for(0.3);
        assert!(
            client
                .got
                .iter()
                .any(|m| matches!(m.message, DeviceMessage::HelloReply(r) if r.accepted)),
            "round {round}: the hello opens the session"
        );
        request_id += 1;
        drop(client);
    }
    handle.stop();
    let report = thread.join().unwrap();
    // Whether the served loop saw a client's hang-up before the next one connected (a clean
    // hand-over) or after (a takeover) depends on its timing under load; either way each new
    // client started unconnected, which the rounds above checked.
    assert_eq!(report.clients, 5, "{report}");
}
