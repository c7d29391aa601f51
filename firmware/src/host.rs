//! [`HostBoard`]: the board of the simulator and the tests. Virtual time that advances one
//! control period per tick, a sensor sample the caller sets, the last driven actuators, and
//! two fixed byte queues standing in for the serial link. No allocation, so it builds for
//! every target; on the MCUs it is simply unused.
//!
//! A closed loop against a plant runs, per tick: `board.set_sample(plant sensors)`,
//! `board.wait_tick()`, [`crate::run_tick`], then the plant integrates one period with
//! `board.driven()`. Host bytes go in with [`HostBoard::push_rx`]; device bytes come out of
//! [`HostBoard::take_tx`].
//!
//! The transmit queue takes up to its capacity, [`HOST_TX_LEN`] unless set otherwise
//! ([`HostBoard::set_tx_capacity`]). A caller that empties it every tick (the tests, the
//! in-process simulator on an ideal line) sees every byte in the tick that sent it. A caller
//! that models a serial line sets the capacity to 0 and drains the core's transmit ring
//! itself, as the UART's interrupt would, as fast as the line takes bytes
//! ([`crate::Controller::pending_tx`]): the backlog then stays in the ring, where telemetry
//! is paced by it, and nothing waits in a board buffer the core cannot see.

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
    tx_capacity: usize,
    /// How long each tick takes on this board's clock, µs ([`HostBoard::set_step_time_us`]).
    step_us: u64,
    /// The clock was read since the tick began: later reads see the tick's time spent.
    read_in_tick: bool,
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
            tx_capacity: HOST_TX_LEN,
            step_us: 0,
            read_in_tick: false,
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

    /// From the next tick on, each tick takes `us` on this board's clock: the first clock
    /// read of a tick gives the tick's start, every later one the start plus `us`, so the
    /// driver loop reports `us` as the step's execution time ([`crate::run_tick`]); the
    /// ticks stay a control period apart. A served virtual exo passes its loop's real
    /// lateness here. 0 (the default): a tick takes no time.
    pub fn set_step_time_us(&mut self, us: u64) {
        self.step_us = us;
    }

    /// Drops the host bytes not yet read by the core.
    pub fn clear_rx(&mut self) {
        self.rx_len = 0;
    }

    /// Host bytes queued and not yet read by the core.
    pub fn rx_waiting(&self) -> usize {
        self.rx_len
    }

    /// How many bytes the transmit queue takes at most (at most [`HOST_TX_LEN`]); 0: none,
    /// the caller drains the core's ring itself.
    pub fn set_tx_capacity(&mut self, bytes: usize) {
        self.tx_capacity = bytes.min(HOST_TX_LEN);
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
        self.read_in_tick = false;
    }

    fn now_us(&mut self) -> u64 {
        if core::mem::replace(&mut self.read_in_tick, true) {
            self.now_us + self.step_us
        } else {
            self.now_us
        }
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
        let n = bytes
            .len()
            .min(self.tx_capacity.saturating_sub(self.tx_len));
        self.tx[self.tx_len..self.tx_len + n].copy_from_slice(&bytes[..n]);
        self.tx_len += n;
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_takes_the_step_time_on_the_clock_and_ticks_stay_a_period_apart() {
        let mut board = HostBoard::new();
        board.set_step_time_us(1_700);
        board.wait_tick();
        let start = board.now_us();
        assert_eq!(start, CONTROL_PERIOD_US as u64);
        assert_eq!(board.now_us(), start + 1_700);
        board.wait_tick();
        assert_eq!(board.now_us(), start + CONTROL_PERIOD_US as u64);
    }

    #[test]
    fn transmit_takes_up_to_the_capacity_and_none_at_capacity_0() {
        let mut board = HostBoard::new();
        let bytes = [7u8; 40];
        board.wait_tick();
        board.set_tx_capacity(16);
        assert_eq!(board.transmit(&bytes), 16);
        assert_eq!(board.transmit(&bytes), 0, "full");
        let mut out = [0u8; 8];
        assert_eq!(board.take_tx(&mut out[..5]), 5);
        assert_eq!(board.transmit(&bytes), 5, "refilled as far as it was taken");
        board.set_tx_capacity(0);
        assert_eq!(
            board.take_tx(&mut [0u8; 64]),
            16,
            "what it held still comes out"
        );
        assert_eq!(board.transmit(&bytes), 0, "capacity 0 takes nothing");
    }
}
