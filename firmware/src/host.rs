//! [`HostBoard`]: the board of the simulator and the tests. Virtual time that advances one
//! control period per tick, a sensor sample the caller sets, the last driven actuators, and
//! two fixed byte queues standing in for the serial link. No allocation, so it builds for
//! every target; on the MCUs it is simply unused.
//!
//! A closed loop against a plant runs, per tick: `board.set_sample(plant sensors)`,
//! `board.wait_tick()`, [`crate::run_tick`], then the plant integrates one period with
//! `board.driven()`. Host bytes go in with [`HostBoard::push_rx`]; device bytes come out of
//! [`HostBoard::take_tx`].

use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::{Actuators, Board as BoardKind};

use crate::CONTROL_PERIOD_US;
use crate::board::Board;

/// Capacity of the host → device queue, bytes.
pub const HOST_RX_LEN: usize = 512;
/// Capacity of the device → host queue, bytes.
pub const HOST_TX_LEN: usize = 1_024;

/// A board in virtual time.
pub struct HostBoard {
    now_us: u64,
    sample: SensorSample,
    driven: Actuators,
    rx: [u8; HOST_RX_LEN],
    rx_len: usize,
    tx: [u8; HOST_TX_LEN],
    tx_len: usize,
}

impl Default for HostBoard {
    fn default() -> Self {
        Self::new()
    }
}

impl HostBoard {
    /// Time 0, an all-zero sample (which the supervisor faults until a real one is set).
    pub const fn new() -> HostBoard {
        HostBoard {
            now_us: 0,
            sample: SensorSample {
                angle_counts: [0; 2],
                pressure_adc: 0,
                force_adc: [0; 2],
            },
            driven: Actuators::SAFE,
            rx: [0; HOST_RX_LEN],
            rx_len: 0,
            tx: [0; HOST_TX_LEN],
            tx_len: 0,
        }
    }

    /// Virtual time, µs.
    pub fn time_us(&self) -> u64 {
        self.now_us
    }

    /// The sample the next tick reads.
    pub fn set_sample(&mut self, sample: SensorSample) {
        self.sample = sample;
    }

    /// The actuators driven by the last tick.
    pub fn driven(&self) -> Actuators {
        self.driven
    }

    /// Queues host bytes for the device; returns how many fit.
    pub fn push_rx(&mut self, bytes: &[u8]) -> usize {
        let n = bytes.len().min(HOST_RX_LEN - self.rx_len);
        self.rx[self.rx_len..self.rx_len + n].copy_from_slice(&bytes[..n]);
        self.rx_len += n;
        n
    }

    /// Moves the device's bytes into `out`; returns how many.
    pub fn take_tx(&mut self, out: &mut [u8]) -> usize {
        let n = out.len().min(self.tx_len);
        out[..n].copy_from_slice(&self.tx[..n]);
        self.tx.copy_within(n..self.tx_len, 0);
        self.tx_len -= n;
        n
    }
}

impl Board for HostBoard {
    const KIND: BoardKind = BoardKind::HostSimulator;

    fn wait_tick(&mut self) {
        self.now_us += CONTROL_PERIOD_US as u64;
    }

    fn now_us(&mut self) -> u64 {
        self.now_us
    }

    fn read_sensors(&mut self) -> SensorSample {
        self.sample
    }

    fn drive(&mut self, actuators: Actuators) {
        self.driven = actuators;
    }

    fn receive(&mut self, buf: &mut [u8]) -> usize {
        let n = buf.len().min(self.rx_len);
        buf[..n].copy_from_slice(&self.rx[..n]);
        self.rx.copy_within(n..self.rx_len, 0);
        self.rx_len -= n;
        n
    }

    fn transmit(&mut self, bytes: &[u8]) -> usize {
        let n = bytes.len().min(HOST_TX_LEN - self.tx_len);
        self.tx[self.tx_len..self.tx_len + n].copy_from_slice(&bytes[..n]);
        self.tx_len += n;
        n
    }
}
