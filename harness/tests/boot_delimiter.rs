//! WIRE.md §2, the boot delimiter: a device that resets while a frame is on the wire sends
//! a lone 0x00 before its first frame after the reset, so a host that keeps reading (and
//! knows nothing of the reset) loses only the frame that was cut: the next one decodes.
//! The virtual exo on a 115 200 baud line, telemetry every 1 ms (the line is always busy),
//! power-cycled through the simulator channel at five points inside a frame.

use kneexo_harness::targets::line::IDEAL_LINK;
use kneexo_harness::targets::sim::Rig;
use kneexo_plant_sim::Params;
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::sim::{LinkSetup, PlantSetup, SimCommand, SimPump, SimRequest};
use kneexo_protocol::{
    Command, Config, Decoder, DeviceMessage, DeviceToHost, Feed, HostToDevice, frame,
};

const LINE: LinkSetup = LinkSetup {
    baud: 115_200,
    ..IDEAL_LINK
};

fn send(rig: &mut Rig, request_id: u16, command: Command) {
    let wire = frame::Frame::new(&HostToDevice {
        request_id,
        command,
    })
    .unwrap();
    rig.host_wrote(wire.as_bytes());
}

fn hello() -> Command {
    Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    }
}

/// Every message in `bytes`, and how many frames were rejected.
fn decode(decoder: &mut Decoder<DeviceToHost>, mut bytes: &[u8]) -> (Vec<DeviceToHost>, u32) {
    let mut got = Vec::new();
    let mut rejected = 0;
    loop {
        match decoder.feed(bytes) {
            Feed::Consumed => return (got, rejected),
            Feed::Message { message, rest } => {
                got.push(message);
                bytes = rest;
            }
            Feed::Error { rest, .. } => {
                rejected += 1;
                bytes = rest;
            }
        }
    }
}

#[test]
fn a_frame_cut_by_a_reset_costs_that_frame_only_five_of_five() {
    let setup = PlantSetup {
        pump: SimPump::Bd04a20l,
        seated_angle_urad: None,
        right_leg_delay_us: 0,
        right_seated_offset_urad: 0,
        tremor_urad: 0,
        seed: 1,
    };
    let mut recovered = 0;
    // Where the reset cuts the frame in flight: after 1 body byte, a quarter, half, three
    // quarters of it, all but its last body byte.
    for part in 0..5 {
        let mut rig = Rig::new(Params::default(), 1, LINE).unwrap();
        let mut decoder = Decoder::<DeviceToHost>::new();
        let mut stream = Vec::new();
        send(&mut rig, 1, hello());
        let mut fast = Config {
            telemetry_period_ms: 1,
            ..kneexo_firmware::DEFAULT_CONFIG
        };
        fast.heartbeat_timeout_ms = 1_000;
        send(&mut rig, 2, Command::Configure(fast));
        for _ in 0..200 {
            rig.period(&mut stream).unwrap();
        }
        // A whole frame late in the stream: its delimiter before it at `start - 1`, its body
        // `start..end`, its own delimiter at `end`.
        let zeros: Vec<usize> = (0..stream.len()).filter(|&i| stream[i] == 0).collect();
        let (start, end) = (zeros[zeros.len() - 2] + 1, zeros[zeros.len() - 1]);
        let body = end - start;
        let sent = [1, body / 4, body / 2, 3 * body / 4, body - 1][part];
        // The device resets after sending `sent` bytes of that body: the host never gets
        // the rest.
        let before = &stream[..start + sent];
        let (got, _) = decode(&mut decoder, before);
        assert!(
            got.iter()
                .any(|m| matches!(m.message, DeviceMessage::Telemetry(_))),
            "the stream ran before the reset"
        );
        let reply = rig.simulate(SimRequest {
            request_id: 9,
            command: SimCommand::Reset(setup),
        });
        assert_eq!(reply.request_id(), 9);
        // After the reset: the host, knowing nothing of it, says hello again and reads on
        // with the same decoder.
        let mut after = Vec::new();
        send(&mut rig, 3, hello());
        for _ in 0..50 {
            rig.period(&mut after).unwrap();
        }
        assert_eq!(after.first(), Some(&0x00), "the boot delimiter comes first");
        let (got, rejected) = decode(&mut decoder, &after);
        assert_eq!(
            rejected, 1,
            "only the frame the reset cut ({sent} of {body} bytes)"
        );
        // The rebooted device numbers from 0: its first frame is the one with seq 0.
        let first_kept = got.first().is_some_and(|m| m.seq == 0);
        let answered = got.iter().any(|m| {
            matches!(m.message, DeviceMessage::HelloReply(r) if r.accepted && r.request_id == 3)
        });
        if first_kept && answered {
            recovered += 1;
        }
    }
    assert_eq!(recovered, 5, "the first frame after the reset decoded");
}
