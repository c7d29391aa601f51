//! The virtual exo: the firmware core on a [`HostBoard`] and the plant simulator, stepped in
//! lock-step at the firmware's control rate. [`SimTarget`] runs it on virtual time as the
//! default `--target sim`; every message between harness and firmware crosses as protocol
//! bytes through the real encoder and decoder, and so do the simulator-channel requests.

mod model;

pub use model::PlantModel;

use std::collections::VecDeque;

use kneexo_firmware::board::Board as _;
use kneexo_firmware::{CONTROL_PERIOD_US, Controller, HostBoard, run_tick};
use kneexo_plant_sim::{BD_04A_20L, BD_07A_35L, Params, Plant, PlantError};
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::sim::{SimCommand, SimRefusal, SimReply, SimRequest};
use kneexo_protocol::{Board, Decoder, Feed, Leg, frame};

use crate::scenario::{PumpModel, SimSettings};
use crate::transport::{SimulatorChannel, Transport, TransportError};

/// Plant parameters for a scenario's simulator settings.
pub fn plant_params(sim: &SimSettings) -> Params {
    let mut p = Params::with_pump(match sim.pump {
        PumpModel::Bd04a20l => BD_04A_20L,
        PumpModel::Bd07a35l => BD_07A_35L,
    });
    if let Some(seated) = sim.seated_angle_rad {
        p.human.seated_angle_rad = seated;
    }
    p.human.right_leg_delay_s = sim.right_leg_delay_s;
    p.human.right_seated_offset_rad = sim.right_seated_offset_rad;
    p.human.tremor_rad = sim.tremor_rad;
    p
}

/// The firmware and the plant, one control tick at a time.
pub struct VirtualExo {
    plant: Plant,
    board: HostBoard,
    controller: Controller,
    pending_rx: VecDeque<u8>,
    tx: Vec<u8>,
    tx_limit: usize,
}

impl VirtualExo {
    /// A virtual exo at time 0: the subject seated, the firmware just booted.
    pub fn new(params: Params, seed: u64) -> Result<VirtualExo, PlantError> {
        let mut controller = Controller::new(Board::HostSimulator, SensorCalibration::DEFAULT);
        // As the firmware's own main loop does before its first tick.
        controller.prepare();
        Ok(VirtualExo {
            plant: Plant::new(params, seed)?,
            board: HostBoard::new(),
            controller,
            pending_rx: VecDeque::new(),
            tx: Vec::with_capacity(4096),
            tx_limit: usize::MAX,
        })
    }

    /// Holds at most `bytes` of device output outside the board, like a UART's FIFO: the
    /// rest waits in the board's queue and the firmware's transmit ring, which drop and count
    /// what does not fit, as on the board. Unlimited by default.
    pub fn limit_tx(&mut self, bytes: usize) {
        self.tx_limit = bytes;
    }

    /// Moves at most `max` bytes of what the device sent into `out`.
    pub fn transmit_up_to(&mut self, out: &mut Vec<u8>, max: usize) {
        let n = max.min(self.tx.len());
        out.extend(self.tx.drain(..n));
    }

    /// Time since boot, µs.
    pub fn time_us(&self) -> u64 {
        self.board.time_us()
    }

    /// Queues bytes from the host; the board takes them as its receive buffer has room.
    pub fn receive(&mut self, bytes: &[u8]) {
        self.pending_rx.extend(bytes);
    }

    /// Moves what the device sent into `out`.
    pub fn transmit(&mut self, out: &mut Vec<u8>) {
        out.append(&mut self.tx);
    }

    /// One control tick: the board reads the plant's sensors, the firmware steps, the plant
    /// integrates one period with the driven actuators.
    pub fn tick(&mut self) -> Result<(), PlantError> {
        let (a, b) = self.pending_rx.as_slices();
        let taken = self.board.push_rx(a);
        let taken = if taken == a.len() {
            taken + self.board.push_rx(b)
        } else {
            taken
        };
        self.pending_rx.drain(..taken);
        self.board.set_sample(self.plant.sensors());
        self.board.wait_tick();
        run_tick(&mut self.board, &mut self.controller);
        self.plant
            .step(CONTROL_PERIOD_US as f64 * 1e-6, self.board.driven())?;
        let mut buf = [0u8; 256];
        loop {
            let room = self.tx_limit.saturating_sub(self.tx.len()).min(buf.len());
            let n = self.board.take_tx(&mut buf[..room]);
            if n == 0 {
                break;
            }
            self.tx.extend_from_slice(&buf[..n]);
        }
        Ok(())
    }

    /// The plant (true state).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The firmware core.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Carries out a simulator-channel request.
    pub fn simulate(&mut self, request: SimRequest) -> SimReply {
        let request_id = request.request_id;
        let nack = |reason| SimReply::Nack { request_id, reason };
        let ok = SimReply::Ack { request_id };
        match request.command {
            SimCommand::Cue(cue) => match self.plant.cue(cue) {
                Ok(()) => ok,
                Err(_) => nack(SimRefusal::InvalidValue),
            },
            SimCommand::InjectFault(f) => match self.plant.inject(f) {
                Ok(()) => ok,
                Err(PlantError::TooManyFaults(_)) => nack(SimRefusal::TooManyFaults),
                Err(_) => nack(SimRefusal::InvalidValue),
            },
            SimCommand::ClearFaults => {
                self.plant.clear_faults();
                ok
            }
            SimCommand::Status => SimReply::Status {
                request_id,
                sim_time_us: self.time_us(),
                knee_angle_mrad: Leg::BOTH
                    .map(|l| (self.plant.knee_angle_rad(l) * 1e3).round() as i16),
                injected_faults: self.plant.faults().active().len().min(u8::MAX as usize) as u8,
            },
        }
    }
}

/// `--target sim`: the virtual exo on virtual time, as fast as the machine runs it.
pub struct SimTarget {
    exo: VirtualExo,
    next_sim_id: u16,
}

impl SimTarget {
    /// A simulator with the scenario's plant settings and seed.
    pub fn new(sim: &SimSettings, seed: u64) -> Result<SimTarget, PlantError> {
        Ok(SimTarget {
            exo: VirtualExo::new(plant_params(sim), seed)?,
            next_sim_id: 1,
        })
    }

    /// The virtual exo inside.
    pub fn exo(&self) -> &VirtualExo {
        &self.exo
    }
}

impl Transport for SimTarget {
    fn describe(&self) -> String {
        "sim".into()
    }

    fn now_s(&self) -> f64 {
        self.exo.time_us() as f64 / 1e6
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.exo.receive(bytes);
        Ok(())
    }

    fn wait(&mut self, until_s: f64, rx: &mut Vec<u8>) -> Result<(), TransportError> {
        // Like a real link, return as soon as the device has sent something, so that every
        // message is stamped with the host time of the tick that sent it. Compare on the same
        // conversion `now_s` uses, so that waiting until a time read from `now_s` ends.
        let before = rx.len();
        while self.now_s() < until_s && rx.len() == before {
            self.exo
                .tick()
                .map_err(|e| TransportError::Simulator(e.to_string()))?;
            self.exo.transmit(rx);
        }
        self.exo.transmit(rx);
        Ok(())
    }

    fn simulator(&mut self) -> Option<&mut dyn SimulatorChannel> {
        Some(self)
    }
}

impl SimulatorChannel for SimTarget {
    fn request(&mut self, command: SimCommand) -> Result<SimReply, TransportError> {
        let request = SimRequest {
            request_id: self.next_sim_id,
            command,
        };
        self.next_sim_id = self.next_sim_id.wrapping_add(1);
        let request: SimRequest = through_wire(&request)?;
        let reply = self.exo.simulate(request);
        through_wire(&reply)
    }
}

/// Encodes a message into a frame and decodes it again, as a link would carry it.
fn through_wire<T>(msg: &T) -> Result<T, TransportError>
where
    T: serde::Serialize + serde::de::DeserializeOwned,
{
    let mut wire = [0u8; frame::MAX_FRAME_LEN];
    let n = frame::encode(msg, &mut wire).map_err(|e| TransportError::Simulator(e.to_string()))?;
    match Decoder::<T>::new().feed(&wire[..n]) {
        Feed::Message { message, .. } => Ok(message),
        Feed::Error { error, .. } => Err(TransportError::Simulator(error.to_string())),
        Feed::Consumed => Err(TransportError::Simulator("frame did not end".into())),
    }
}
