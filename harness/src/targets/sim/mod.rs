//! The virtual exo: the firmware core on a [`HostBoard`] and the plant simulator, stepped in
//! lock-step at the firmware's control rate. [`SimTarget`] runs it on virtual time as the
//! default `--target sim`; every message between harness and firmware crosses as protocol
//! bytes through the real encoder and decoder, and so do the simulator-channel requests.
//!
//! The [`Rig`] puts any device under test with its plant ([`Exo`]) on the line: the host
//! core here, or the board firmware emulated by `crate::targets::avr` (`--target avr`), so
//! that every scenario and the whole simulator channel work the same against either.

mod model;

pub use model::PlantModel;

use std::collections::VecDeque;

use kneexo_firmware::board::Board as _;
use kneexo_firmware::{CONTROL_PERIOD_US, Controller, HostBoard, run_tick};
use kneexo_plant_sim::{BD_04A_20L, BD_07A_35L, Params, Plant, PlantError};
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::sim::{
    LinkSetup, PlantSetup, SimCommand, SimPump, SimRefusal, SimReply, SimRequest,
};
use kneexo_protocol::{
    Board, CalibrationRecord, Decoder, Feed, Leg, ResetCause, StoredCalibration, frame,
};

use crate::scenario::SimSettings;
use crate::targets::line::{IDEAL_LINK, Line};
use crate::targets::transport::{EmulatedFirmware, SimulatorChannel, Transport, TransportError};

/// Why a device under test could not run a period.
#[derive(Debug, thiserror::Error)]
pub enum ExoError {
    /// The plant could not be built or stepped.
    #[error("simulator: {0}")]
    Plant(#[from] PlantError),
    /// The emulated board could not be loaded or stopped running.
    #[cfg(feature = "avr")]
    #[error(transparent)]
    Board(#[from] crate::targets::avr::BoardError),
}

/// A device under test and the plant it drives, one control period at a time on its own
/// clock: what a [`Rig`] puts on its serial line.
pub trait Exo {
    /// The target's name in traces and reports (`sim`, `avr:PATH`).
    fn describe(&self) -> String;
    /// The emulated firmware's identity, if the device under test is an emulated board.
    fn firmware(&self) -> Option<EmulatedFirmware> {
        None
    }
    /// Time since boot, µs.
    fn time_us(&self) -> u64;
    /// Queues bytes from the host; the device takes them as its UART would.
    fn receive(&mut self, bytes: &[u8]);
    /// On a line with a baud rate (`true`), the device's bytes wait in the device until
    /// [`Exo::transmit_up_to`] takes them, so that the firmware paces its output by them.
    fn pace_tx(&mut self, paced: bool);
    /// Moves at most `max` bytes of what the device sent into `out`.
    fn transmit_up_to(&mut self, out: &mut Vec<u8>, max: usize);
    /// One control period of device and plant.
    fn tick(&mut self) -> Result<(), ExoError>;
    /// Host bytes that reached the device and wait unread by it: the core reads at most
    /// `kneexo_firmware::board::MAX_RX_PER_TICK` bytes a tick, so a host that sends faster
    /// queues its later frames behind (an emulated board: the bytes its UART has not
    /// taken yet).
    fn input_waiting(&self) -> usize;
    /// The next tick's execution time on the board's clock, µs, as the served loop measures
    /// it on the wall clock (its lateness): the device reports it as its step time
    /// (`worst_step_us`, `mean_step_us`, overruns). The emulated board measures its own.
    fn step_time(&mut self, us: u64);
    /// Ends the device's session as if its host had gone (a new client arrived): the next
    /// frame it accepts is a hello. The emulated board cannot be reached inside: it keeps
    /// its session, as a board whose serial adapter does not reset it on open.
    fn end_session(&mut self);
    /// The plant (true state).
    fn plant(&self) -> &Plant;
    /// The plant, to cue the subject or inject faults.
    fn plant_mut(&mut self) -> &mut Plant;
    /// A power cycle into a new plant: the device boots again at time 0; on an error the
    /// device under test is left as it was.
    fn power_cycle(&mut self, params: Params, seed: u64) -> Result<(), ExoError>;
}

impl<E: Exo + ?Sized> Exo for Box<E> {
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn firmware(&self) -> Option<EmulatedFirmware> {
        (**self).firmware()
    }
    fn time_us(&self) -> u64 {
        (**self).time_us()
    }
    fn receive(&mut self, bytes: &[u8]) {
        (**self).receive(bytes);
    }
    fn pace_tx(&mut self, paced: bool) {
        (**self).pace_tx(paced);
    }
    fn transmit_up_to(&mut self, out: &mut Vec<u8>, max: usize) {
        (**self).transmit_up_to(out, max);
    }
    fn tick(&mut self) -> Result<(), ExoError> {
        (**self).tick()
    }
    fn input_waiting(&self) -> usize {
        (**self).input_waiting()
    }
    fn end_session(&mut self) {
        (**self).end_session();
    }
    fn step_time(&mut self, us: u64) {
        (**self).step_time(us);
    }
    fn plant(&self) -> &Plant {
        (**self).plant()
    }
    fn plant_mut(&mut self) -> &mut Plant {
        (**self).plant_mut()
    }
    fn power_cycle(&mut self, params: Params, seed: u64) -> Result<(), ExoError> {
        (**self).power_cycle(params, seed)
    }
}

/// The plant a scenario's simulator settings and seed describe, as the simulator channel's
/// [`SimCommand::Reset`] carries it (angles rounded to µrad, times to µs).
pub fn plant_setup(sim: &SimSettings, seed: u64) -> PlantSetup {
    let urad = |rad: f64| (rad * 1e6).round();
    PlantSetup {
        pump: sim.pump,
        seated_angle_urad: sim.seated_angle_rad.map(|a| urad(a).max(0.0) as u32),
        right_leg_delay_us: (sim.right_leg_delay_s * 1e6).round().max(0.0) as u32,
        right_seated_offset_urad: urad(sim.right_seated_offset_rad) as i32,
        tremor_urad: urad(sim.tremor_rad).max(0.0) as u32,
        seed,
    }
}

/// Plant parameters for a plant setup. The in-process simulator, a served one after its
/// reset and the model checks all build their plant here, so that they agree bit for bit.
pub fn plant_params(setup: &PlantSetup) -> Params {
    let mut p = Params::with_pump(match setup.pump {
        SimPump::Bd04a20l => BD_04A_20L,
        SimPump::Bd07a35l => BD_07A_35L,
    });
    if let Some(seated) = setup.seated_angle_urad {
        p.human.seated_angle_rad = f64::from(seated) * 1e-6;
    }
    p.human.right_leg_delay_s = f64::from(setup.right_leg_delay_us) * 1e-6;
    p.human.right_seated_offset_rad = f64::from(setup.right_seated_offset_urad) * 1e-6;
    p.human.tremor_rad = f64::from(setup.tremor_urad) * 1e-6;
    p
}

/// The plant of a scenario's simulator settings and seed: [`plant_params`] of its setup
/// with the values of the identification results its `[sim] identified` names, tagged
/// measured. The simulators keep those across a [`SimCommand::Reset`] (a power cycle keeps
/// the rig's own measured values); every other setting comes from the setup.
pub fn scenario_plant(sim: &SimSettings, seed: u64) -> Params {
    scenario_plant_of(sim, &plant_setup(sim, seed))
}

fn scenario_plant_of(sim: &SimSettings, setup: &PlantSetup) -> Params {
    let mut p = plant_params(setup);
    for identified in &sim.identified {
        identified.apply(&mut p);
    }
    p
}

/// The firmware and the plant, one control tick at a time.
pub struct VirtualExo {
    plant: Plant,
    board: HostBoard,
    controller: Controller,
    pending_rx: VecDeque<u8>,
}

impl VirtualExo {
    /// A virtual exo at time 0: the subject seated, the firmware just booted, calibrated to
    /// its plant's zeros (the nominal record: the plant's sensors have no offset of their
    /// own; an injected `SensorOffset` is one calibration can find).
    pub fn new(params: Params, seed: u64) -> Result<VirtualExo, PlantError> {
        VirtualExo::with_calibration(
            params,
            seed,
            StoredCalibration::Valid(CalibrationRecord::NOMINAL),
        )
    }

    /// A virtual exo at time 0 whose firmware holds `stored` as its calibration.
    pub fn with_calibration(
        params: Params,
        seed: u64,
        stored: StoredCalibration,
    ) -> Result<VirtualExo, PlantError> {
        let mut controller =
            Controller::new(Board::HostSimulator, SensorCalibration::DEFAULT, stored);
        controller.set_reset_cause(ResetCause::PowerOn);
        // As the firmware's own main loop does before its first tick.
        controller.prepare();
        Ok(VirtualExo {
            plant: Plant::new(params, seed)?,
            board: HostBoard::new(),
            controller,
            pending_rx: VecDeque::new(),
        })
    }

    /// The firmware core.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }
}

impl Exo for VirtualExo {
    fn describe(&self) -> String {
        "sim".into()
    }

    fn time_us(&self) -> u64 {
        self.board.time_us()
    }

    fn receive(&mut self, bytes: &[u8]) {
        self.pending_rx.extend(bytes);
    }

    /// On a serial line (`true`): the board buffers nothing and the device's bytes leave
    /// the core's transmit ring only as [`Exo::transmit_up_to`] takes them, as a UART's
    /// interrupt moves them to the line, so that the backlog stays where the firmware paces
    /// its telemetry by it. Off (`false`, the default): every byte comes out in the tick
    /// that sent it.
    fn pace_tx(&mut self, paced: bool) {
        self.board.set_tx_capacity(if paced {
            0
        } else {
            kneexo_firmware::host::HOST_TX_LEN
        });
    }

    /// The board's queue first, then the core's transmit ring.
    fn transmit_up_to(&mut self, out: &mut Vec<u8>, max: usize) {
        let mut buf = [0u8; 256];
        let mut left = max;
        while left > 0 {
            let take = left.min(buf.len());
            let n = self.board.take_tx(&mut buf[..take]);
            if n == 0 {
                break;
            }
            out.extend_from_slice(&buf[..n]);
            left -= n;
        }
        while left > 0 {
            let pending = self.controller.pending_tx();
            let n = pending.len().min(left);
            if n == 0 {
                break;
            }
            out.extend_from_slice(&pending[..n]);
            self.controller.consume_tx(n);
            left -= n;
        }
    }

    /// The board reads the plant's sensors, the firmware steps, the plant integrates one
    /// period with the driven actuators.
    fn tick(&mut self) -> Result<(), ExoError> {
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
        Ok(())
    }

    fn input_waiting(&self) -> usize {
        self.pending_rx.len() + self.board.rx_waiting()
    }

    fn step_time(&mut self, us: u64) {
        self.board.set_step_time_us(us);
    }

    /// Also drops what the departed host had sent and the device had not read yet.
    fn end_session(&mut self) {
        self.pending_rx.clear();
        self.board.clear_rx();
        self.controller.end_session(self.board.time_us());
    }

    fn plant(&self) -> &Plant {
        &self.plant
    }

    fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    /// The calibration survives, as in the board's EEPROM.
    fn power_cycle(&mut self, params: Params, seed: u64) -> Result<(), ExoError> {
        let stored = self.controller.calibration();
        *self = VirtualExo::with_calibration(params, seed, stored)?;
        Ok(())
    }
}

/// A device under test with its plant ([`Exo`]: the virtual exo by default, or an emulated
/// board) on its serial [`Line`], one control period at a time, on the device's own clock:
/// what `--target sim` and `--target avr` run as fast as they can and `kneexo sim serve`
/// paces to wall-clock time. It answers the whole simulator channel: the subject and the
/// plant's faults (through [`Rig::simulate`]), the power cycle and the link.
pub struct Rig<E: Exo = VirtualExo> {
    exo: E,
    line: Line,
    /// The line it started with, which a reset restores.
    base_link: LinkSetup,
    last_period_s: f64,
    at_device: Vec<u8>,
    from_device: Vec<u8>,
    /// Periods since the last reset at whose end host bytes waited unread at the device.
    input_waited_ticks: u32,
}

impl Rig {
    /// A virtual exo at time 0 with `params` and `seed`, on a line with `link`'s settings.
    pub fn new(params: Params, seed: u64, link: LinkSetup) -> Result<Rig, PlantError> {
        Ok(Rig::with_exo(VirtualExo::new(params, seed)?, link))
    }
}

impl<E: Exo> Rig<E> {
    /// A device under test just booted, on a line with `link`'s settings.
    pub fn with_exo(mut exo: E, link: LinkSetup) -> Rig<E> {
        let line = Line::new(link);
        exo.pace_tx(line.paced());
        Rig {
            exo,
            line,
            base_link: link,
            last_period_s: 0.0,
            at_device: Vec::new(),
            from_device: Vec::new(),
            input_waited_ticks: 0,
        }
    }

    /// Time of the virtual exo, s since its boot.
    pub fn now_s(&self) -> f64 {
        self.exo.time_us() as f64 / 1e6
    }

    /// The device under test.
    pub fn exo(&self) -> &E {
        &self.exo
    }

    /// The line.
    pub fn line(&self) -> &Line {
        &self.line
    }

    /// The line, to cut it by hand or forget a departed client's bytes.
    pub fn line_mut(&mut self) -> &mut Line {
        &mut self.line
    }

    /// Bytes the host wrote; they reach the device as the line carries them.
    pub fn host_wrote(&mut self, bytes: &[u8]) {
        self.line.host_wrote(bytes);
    }

    /// Between two ticks, `into_period_s` after the last one began: carries the line on —
    /// the host's bytes towards the board's receive buffer (the firmware reads them at its
    /// next tick), the device's next bytes onto the wire — and appends what reached the host
    /// to `to_host`. A served exo calls this every fraction of a period, so that bytes move
    /// when the line would move them rather than once a tick; in process the ticks alone
    /// carry the line.
    pub fn carry(&mut self, into_period_s: f64, to_host: &mut Vec<u8>) {
        let period_s = f64::from(CONTROL_PERIOD_US) * 1e-6;
        let now_s = self.last_period_s + into_period_s.clamp(0.0, period_s * 0.999);
        self.towards_device(now_s);
        self.towards_host(now_s, to_host);
    }

    /// One control period: the host's bytes across the line into the board, one tick of
    /// firmware and plant, the device's output across the line; what reached the host is
    /// appended to `to_host`.
    pub fn period(&mut self, to_host: &mut Vec<u8>) -> Result<(), ExoError> {
        let now_s = self.now_s();
        self.last_period_s = now_s;
        self.towards_device(now_s);
        self.exo.tick()?;
        if self.exo.input_waiting() > 0 {
            self.input_waited_ticks = self.input_waited_ticks.saturating_add(1);
        }
        self.towards_host(now_s, to_host);
        Ok(())
    }

    /// The next tick's execution time on the board's clock ([`Exo::step_time`]).
    pub fn step_time(&mut self, us: u64) {
        self.exo.step_time(us);
    }

    /// Ends the device's session: a new client must say hello first ([`Exo::end_session`]).
    pub fn end_session(&mut self) {
        self.exo.end_session();
    }

    /// Periods since the last reset at whose end host bytes that had reached the device
    /// still waited unread (the host sent faster than the device reads, WIRE.md §5).
    pub fn input_waited_ticks(&self) -> u32 {
        self.input_waited_ticks
    }

    /// What reached the device by `now_s` into the board's receive buffer.
    fn towards_device(&mut self, now_s: f64) {
        self.at_device.clear();
        self.line.towards_device(now_s, &mut self.at_device);
        self.exo.receive(&self.at_device);
    }

    /// The device's bytes onto the line as it has room at `now_s`; what reached the host
    /// appended to `to_host`.
    fn towards_host(&mut self, now_s: f64, to_host: &mut Vec<u8>) {
        self.from_device.clear();
        self.exo
            .transmit_up_to(&mut self.from_device, self.line.device_room(now_s));
        self.line.towards_host(now_s, &self.from_device, to_host);
    }

    /// Carries out a simulator-channel request.
    pub fn simulate(&mut self, request: SimRequest) -> SimReply {
        let request_id = request.request_id;
        let nack = |reason| SimReply::Nack { request_id, reason };
        let ok = SimReply::Ack { request_id };
        match request.command {
            SimCommand::Reset(setup) => {
                let mut params = plant_params(&setup);
                self.exo.plant().params().carry_measured(&mut params);
                match self.exo.power_cycle(params, setup.seed) {
                    Ok(()) => {
                        self.line = Line::new(self.base_link);
                        self.exo.pace_tx(self.line.paced());
                        self.last_period_s = 0.0;
                        self.input_waited_ticks = 0;
                        ok
                    }
                    Err(e) => {
                        tracing::warn!("power cycle refused: {e}");
                        nack(SimRefusal::InvalidValue)
                    }
                }
            }
            SimCommand::SetLink(setup) => {
                self.line.set(setup);
                self.exo.pace_tx(self.line.paced());
                ok
            }
            SimCommand::GetLink => SimReply::Link {
                request_id,
                setup: self.line.setup(),
            },
            SimCommand::GetLinkCounters => {
                let (to_device, to_host) = self.line.stats();
                SimReply::LinkCounters {
                    request_id,
                    to_device: to_device.damage(),
                    to_host: to_host.damage(),
                    input_waited_ticks: self.input_waited_ticks,
                }
            }
            SimCommand::CutLink { duration_ms } => {
                self.line
                    .cut_for(self.now_s(), f64::from(duration_ms) * 1e-3);
                ok
            }
            SimCommand::Cue(cue) => match self.exo.plant_mut().cue(cue) {
                Ok(()) => ok,
                Err(_) => nack(SimRefusal::InvalidValue),
            },
            SimCommand::InjectFault(f) => match self.exo.plant_mut().inject(f) {
                Ok(()) => ok,
                Err(PlantError::TooManyFaults(_)) => nack(SimRefusal::TooManyFaults),
                Err(_) => nack(SimRefusal::InvalidValue),
            },
            SimCommand::ClearFaults => {
                self.exo.plant_mut().clear_faults();
                ok
            }
            SimCommand::Status => SimReply::Status {
                request_id,
                sim_time_us: self.exo.time_us(),
                knee_angle_mrad: Leg::BOTH
                    .map(|l| (self.exo.plant().knee_angle_rad(l) * 1e3).round() as i16),
                injected_faults: self
                    .exo
                    .plant()
                    .faults()
                    .active()
                    .len()
                    .min(u8::MAX as usize) as u8,
            },
        }
    }
}

/// `--target sim`: the virtual exo on virtual time, as fast as the machine runs it; with an
/// emulated board instead ([`SimTarget::with_exo`]), `--target avr`.
pub struct SimTarget<E: Exo = VirtualExo> {
    rig: Rig<E>,
    next_sim_id: u16,
}

impl SimTarget {
    /// A simulator with the scenario's plant settings and seed, on an ideal line (a
    /// scenario's `[link]` section impairs it through the simulator channel).
    pub fn new(sim: &SimSettings, seed: u64) -> Result<SimTarget, PlantError> {
        let setup = plant_setup(sim, seed);
        Ok(SimTarget {
            rig: Rig::new(scenario_plant_of(sim, &setup), seed, IDEAL_LINK)?,
            next_sim_id: 1,
        })
    }
}

impl<E: Exo> SimTarget<E> {
    /// A device under test just booted, on an ideal line.
    pub fn with_exo(exo: E) -> SimTarget<E> {
        SimTarget {
            rig: Rig::with_exo(exo, IDEAL_LINK),
            next_sim_id: 1,
        }
    }

    /// The device under test inside.
    pub fn exo(&self) -> &E {
        self.rig.exo()
    }
}

impl<E: Exo> Transport for SimTarget<E> {
    fn describe(&self) -> String {
        self.rig.exo().describe()
    }

    fn firmware(&self) -> Option<EmulatedFirmware> {
        self.rig.exo().firmware()
    }

    fn now_s(&self) -> f64 {
        self.rig.now_s()
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.rig.host_wrote(bytes);
        Ok(())
    }

    fn wait(&mut self, until_s: f64, rx: &mut Vec<u8>) -> Result<(), TransportError> {
        // Like a real link, return as soon as the device has sent something, so that every
        // message is stamped with the host time of the tick that sent it. Compare on the same
        // conversion `now_s` uses, so that waiting until a time read from `now_s` ends.
        let before = rx.len();
        while self.now_s() < until_s && rx.len() == before {
            self.rig
                .period(rx)
                .map_err(|e| TransportError::Simulator(e.to_string()))?;
        }
        Ok(())
    }

    fn simulator(&mut self) -> Option<&mut dyn SimulatorChannel> {
        Some(self)
    }

    /// Nothing is ever stale in process: a reset leaves no bytes behind.
    fn discard_stale_input(&mut self) -> Result<usize, TransportError> {
        Ok(0)
    }
}

impl<E: Exo> SimulatorChannel for SimTarget<E> {
    fn request(&mut self, command: SimCommand) -> Result<SimReply, TransportError> {
        let request = SimRequest {
            request_id: self.next_sim_id,
            command,
        };
        self.next_sim_id = self.next_sim_id.wrapping_add(1);
        let request: SimRequest = through_wire(&request)?;
        let reply = self.rig.simulate(request);
        through_wire(&reply)
    }
}

/// Encodes a message into a frame and decodes it again, as a link would carry it.
fn through_wire<T>(msg: &T) -> Result<T, TransportError>
where
    T: serde::Serialize + serde::de::DeserializeOwned + kneexo_protocol::Channel,
{
    let wire = frame::Frame::new(msg).map_err(|e| TransportError::Simulator(e.to_string()))?;
    match Decoder::<T>::new().feed(wire.as_bytes()) {
        Feed::Message { message, .. } => Ok(message),
        Feed::Error { error, .. } => Err(TransportError::Simulator(error.to_string())),
        Feed::Consumed => Err(TransportError::Simulator("frame did not end".into())),
    }
}
