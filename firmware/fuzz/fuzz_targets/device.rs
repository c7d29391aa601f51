//! The device under fuzz, shared by both targets: the control core stepped at 1 kHz on calm
//! sensor readings, every received byte handed to its receive path, and after every tick
//! the rules that must hold whatever arrived.

use kneexo_firmware::Controller;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::{Actuators, Board, Decoder, DeviceToHost, Feed};

/// The core and a host-side decoder of everything it sends.
pub struct Device {
    controller: Controller,
    sample: SensorSample,
    now_us: u64,
    host: Decoder<DeviceToHost>,
}

impl Device {
    pub fn new() -> Device {
        let cal = SensorCalibration::DEFAULT;
        let knee = cal.counts_from_angle_rad(1.6);
        Device {
            controller: Controller::new(Board::HostSimulator, cal, kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL)),
            sample: SensorSample {
                angle_counts: [knee, knee],
                pressure_adc: cal.adc_from_pressure_pa(101_325.0),
                force_adc: [cal.adc_from_force_n(0.0); 2],
            },
            now_us: 0,
            host: Decoder::new(),
        }
    }

    /// One tick: `bytes` received, then the control step; checks the rules.
    pub fn tick(&mut self, bytes: &[u8]) {
        self.now_us += 1_000;
        self.controller.handle_rx(self.now_us, bytes);
        let out = self.controller.step(self.now_us, &self.sample);
        assert!(
            out == Actuators::SAFE
                || (self.controller.armed() && self.controller.faults().is_empty()),
            "a valve or the pump energised while disarmed or with a fault latched: {out:?}"
        );
        self.drain();
    }

    /// Everything the device sends decodes as device frames: whatever it received, it
    /// never sends a damaged or foreign frame.
    fn drain(&mut self) {
        loop {
            let pending = self.controller.pending_tx();
            if pending.is_empty() {
                return;
            }
            let n = pending.len();
            let mut input = pending;
            loop {
                match self.host.feed(input) {
                    Feed::Consumed => break,
                    Feed::Message { rest, .. } => input = rest,
                    Feed::Error { error, .. } => panic!("the device sent a bad frame: {error:?}"),
                }
            }
            self.controller.consume_tx(n);
        }
    }

    /// A few more ticks with nothing received, so that what the last bytes began ends.
    pub fn settle(&mut self) {
        for _ in 0..5 {
            self.tick(&[]);
        }
    }
}
