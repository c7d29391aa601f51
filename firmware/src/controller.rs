//! [`Controller`]: the sans-IO core a board drives, and the policy of every host command.
//!
//! Per control tick the caller feeds the received bytes ([`Controller::handle_rx`]), runs
//! one [`Controller::step`] with the tick's time and sensor sample, drives the returned
//! actuator word, sends [`Controller::pending_tx`] and reports the tick's execution time
//! ([`Controller::record_step_time`]). The answers to the tick's requests are framed at the
//! end of `step`, after its events and its telemetry frame. Under deferred framing
//! ([`Controller::set_deferred_framing`]) the tick only queues its messages, in the same
//! order and with the same `seq`, and the board frames them between ticks
//! ([`Controller::frame_pending`]). `step` runs, in order: measurement, the supervisor
//! (sensor rules, then the watchdog), latching of what it found, knee estimation, the
//! mode's control law, and the final gate — while a fault is latched or the device is
//! disarmed the output is `Actuators::SAFE`, whatever the control law asked for.
//!
//! Commands (WIRE.md §5): `SetMode` and `Configure` only while disarmed; `Arm` refused while
//! a fault is latched; a fault, the watchdog and the emergency stop disarm; `ClearFault`
//! clears the latched faults whose condition is gone and nacks `FaultPersists` if any
//! remain (`HeartbeatNotResumed` when only `HeartbeatLost` remains because no frame came
//! between the host's silence and the `ClearFault`); `Bench` only armed in bench mode, and
//! its pump is refused (and cut) at the setpoint ceiling; `ReadConfig` answers the
//! configuration in force; `ReadCalibration` answers the stored calibration;
//! `WriteCalibration` only while disarmed, puts a valid record in force and hands it to the
//! board's store when it differs from the one in force (WIRE.md §5 "Calibration"); `Arm`
//! is refused with `NotCalibrated` while the device holds no valid calibration. A hello, accepted or refused, ends the running session: the
//! device disarms (its `ArmChanged` and `PhaseChanged` events go out in the old session,
//! before the hello reply); an accepted hello starts the new one from the default
//! configuration ([`crate::DEFAULT_CONFIG`]) in the mode that was selected.
//!
//! Telemetry (WIRE.md §5): every `telemetry_period_ms`, and besides in the tick in which
//! anything a state-transition check reads changes against the last frame queued — the
//! driven actuator word, either leg's phase, the mode, armed, the latched faults — so a
//! command acknowledged in tick k shows in a telemetry frame queued in tick k, on the wire
//! ahead of the ack (the outbox frames a tick's answers after its telemetry); each frame
//! restarts the period. A due frame the transmit ring has no room for (see
//! [`crate::outbox`]) is deferred to the next tick, never dropped.
//!
//! How a change is noticed, cheaply (a field-by-field comparison of that state cost ≈ 25 µs
//! a step on the ATmega2560): every change of a phase, the mode, armed or the faults is
//! reported by an event in the tick it happens (`Cycle::set_phase`, `set_mode`, `arm`,
//! `disarm`, `latch`, `clear_faults`), and the outbox notes that an event was queued
//! ([`Outbox::take_event_noted`]); the actuator word, which has no event of its own, is
//! compared with the last frame's.

use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::{
    Actuators, Board as BoardKind, CalibrationRecord, Cause, Command, EventKind, Fault, FaultFlags,
    Leg, LegTelemetry, Mode, NO_READING, NackReason, Phase, ResetCause, StoredCalibration,
    Telemetry,
};

use crate::cycle::Cycle;
use crate::detect::{Knee, KneeState};
use crate::endpoint::{Admission, Endpoint, Session};
use crate::limits::SETPOINT_CEILING_PA;
use crate::measure::{Correction, Measurements, Scaling};
use crate::outbox::{Answer, Outbox, calibration_len, config_len};
use crate::pump::{self, PressureBand, Pump};
use crate::received::{Received, Stage};
use crate::settings::Settings;
use crate::supervisor::{Supervisor, angle_fault, force_fault};
use crate::timing::StepTiming;

/// What the step needs from the calibration and the settings in ADC counts. Computed on
/// first use (the calibration's functions are not `const`, so this cannot happen in
/// [`Controller::new`]); a `Configure` derives its band again, the rest depends on the
/// calibration only.
#[derive(Debug, Clone, Copy)]
struct Derived {
    scaling: Scaling,
    band: PressureBand,
    /// The band of the default settings, which every new session starts from (WIRE.md §5):
    /// a hello after a `Configure` costs its tick no soft-float.
    default_band: PressureBand,
    /// Lowest pressure reading at or above the setpoint ceiling: a bench pump stops there.
    ceiling_adc: u16,
}

impl Derived {
    /// Out of line and cold: the step's call of [`derived`] is then a test of the slot
    /// (inlined, its soft-float weighed on every step's registers).
    #[cold]
    #[inline(never)]
    fn new(calibration: &SensorCalibration, settings: &Settings) -> Derived {
        let scaling = Scaling::new(calibration);
        let default_band = PressureBand::new(&Settings::DEFAULT, &scaling);
        Derived {
            scaling,
            band: if *settings == Settings::DEFAULT {
                default_band
            } else {
                PressureBand::new(settings, &scaling)
            },
            default_band,
            ceiling_adc: scaling.pressure_adc_at_or_above(SETPOINT_CEILING_PA as f32),
        }
    }
}

/// The derived values, derived now if not yet. A function of the fields it needs, not of
/// the whole `Controller`, so that the step can borrow them beside the other fields instead
/// of copying them (a copy of `Derived` cost ≈ 50 µs a step on the ATmega2560).
fn derived<'a>(
    slot: &'a mut Option<Derived>,
    calibration: &SensorCalibration,
    settings: &Settings,
) -> &'a Derived {
    slot.get_or_insert_with(|| Derived::new(calibration, settings))
}

/// The correction of a valid stored record.
const fn correction_of(stored: &StoredCalibration) -> Option<Correction> {
    match stored {
        StoredCalibration::Valid(record) => Some(Correction::new(record)),
        _ => None,
    }
}

/// Whether anything may be energised: only armed and with no fault latched. Every output
/// of [`Controller::step`] passes this gate; otherwise it is [`Actuators::SAFE`].
#[inline(always)]
pub const fn outputs_allowed(armed: bool, faults: FaultFlags) -> bool {
    armed && faults.is_empty()
}

/// The control core.
pub struct Controller {
    calibration: SensorCalibration,
    /// The device's zeros, or why it has none.
    stored: StoredCalibration,
    /// A valid record's correction, applied to every sample.
    correction: Option<Correction>,
    /// Where an accepted `WriteCalibration`'s record goes to be kept (the board's EEPROM).
    store: Option<fn(&CalibrationRecord)>,
    derived: Option<Derived>,
    settings: Settings,
    endpoint: Endpoint,
    received: Received,
    outbox: Outbox,
    supervisor: Supervisor,
    faults: FaultFlags,
    mode: Mode,
    armed: bool,
    bench: Actuators,
    knees: [Knee; 2],
    knee_states: [KneeState; 2],
    sample: SensorSample,
    cycle: Cycle,
    pump: Pump,
    output: Actuators,
    timing: StepTiming,
    next_telemetry_us: u64,
    /// The actuator word of the last telemetry frame queued.
    shown_actuators: Actuators,
    /// A change since the last telemetry frame queued: it is due now, room permitting.
    change_due: bool,
}

impl Controller {
    /// A core at boot: unassisted, disarmed, default settings, no session; `stored`: the
    /// calibration the device holds (a board with storage loads it at boot,
    /// [`Controller::load_calibration`]).
    pub const fn new(
        board: BoardKind,
        calibration: SensorCalibration,
        stored: StoredCalibration,
    ) -> Controller {
        Controller {
            calibration,
            stored,
            correction: correction_of(&stored),
            store: None,
            derived: None,
            settings: Settings::DEFAULT,
            endpoint: Endpoint::new(board),
            received: Received::new(),
            outbox: Outbox::booted().with_calibration(stored),
            supervisor: Supervisor::new(),
            faults: FaultFlags::NONE,
            mode: Mode::Unassisted,
            armed: false,
            bench: Actuators::SAFE,
            knees: [Knee::new(), Knee::new()],
            knee_states: [KneeState {
                angle_counts: 0,
                velocity: 0,
                posture: crate::detect::Posture::Unknown,
                became: None,
            }; 2],
            sample: SensorSample {
                angle_counts: [0; 2],
                pressure_adc: 0,
                force_adc: [0; 2],
            },
            cycle: Cycle::new(),
            pump: Pump::new(),
            output: Actuators::SAFE,
            timing: StepTiming::new(),
            next_telemetry_us: 0,
            shown_actuators: Actuators::SAFE,
            change_due: false,
        }
    }

    /// Why the board last started, as every hello reply reports it (`Unknown` until set).
    /// The board sets it once, before the first tick, from its reset flags.
    pub fn set_reset_cause(&mut self, cause: ResetCause) {
        self.endpoint.set_reset_cause(cause);
    }

    /// The calibration the board found in its storage at boot, before the first tick.
    pub fn load_calibration(&mut self, stored: StoredCalibration) {
        self.stored = stored;
        self.correction = correction_of(&stored);
        self.outbox.set_calibration(stored);
    }

    /// Where the records of accepted `WriteCalibration`s go to be kept: called once per
    /// write that changes the record in force, in the tick that carries it out (so it must
    /// return quickly; the board's EEPROM writer only starts there).
    pub fn set_calibration_store(&mut self, store: fn(&CalibrationRecord)) {
        self.store = Some(store);
    }

    /// The calibration the device holds.
    pub fn calibration(&self) -> StoredCalibration {
        self.stored
    }

    /// Derives the count thresholds from the calibration now instead of in the first step
    /// (≈ 2 ms of soft-float on the ATmega2560). [`crate::run`] calls it before its loop.
    pub fn prepare(&mut self) {
        let derived = derived(&mut self.derived, &self.calibration, &self.settings);
        self.supervisor.prepare(&derived.scaling);
    }

    /// Feeds bytes received from the host at `now_us`; every complete request is carried
    /// out at once. Its answer is framed (or, deferred, queued) at the end of the tick's
    /// [`Controller::step`], after the tick's events and telemetry frame (in request order;
    /// see [`crate::outbox`]).
    pub fn handle_rx(&mut self, now_us: u64, bytes: &[u8]) {
        let mut input = bytes;
        while let Some((request, rest)) = self.endpoint.receive(input) {
            input = rest;
            self.carry_out_request(now_us, request, false);
        }
    }

    /// The split receive path ([`crate::received`]), first part, between ticks: feeds
    /// received bytes until one request decodes and queues it; returns how many bytes were
    /// used. While [`crate::received::DECODED_LEN`] requests wait, only the bytes before the
    /// next frame delimiter are taken (they complete no request). The bytes of a frame may
    /// come in any pieces: only its delimiter costs the decoding (COBS, CRC, payload). A
    /// board that uses it does not call [`Controller::handle_rx`].
    pub fn decode_rx(&mut self, bytes: &[u8]) -> usize {
        let bytes = if self.received.is_full() {
            let end = bytes
                .iter()
                .position(|&b| b == kneexo_protocol::frame::DELIMITER)
                .unwrap_or(bytes.len());
            &bytes[..end]
        } else {
            bytes
        };
        match self.endpoint.receive(bytes) {
            Some((request, rest)) => {
                self.received.push(request);
                bytes.len() - rest.len()
            }
            None => bytes.len(),
        }
    }

    /// The next derivation step a decoded `Configure` waits for, if any: the board runs it
    /// between ticks with [`Controller::prepare_decoded`].
    pub fn stage_due(&self) -> Option<Stage> {
        self.received.stage_due()
    }

    /// Runs the next derivation step of the oldest decoded `Configure` ([`Stage`]).
    pub fn prepare_decoded(&mut self) {
        let (slot, calibration) = (&mut self.derived, &self.calibration);
        let settings = &self.settings;
        self.received
            .derive(|new| PressureBand::new(new, &derived(slot, calibration, settings).scaling));
    }

    /// The decoded requests not yet carried out, oldest first.
    pub fn decoded_requests(&self) -> impl Iterator<Item = &kneexo_protocol::HostToDevice> {
        self.received.iter()
    }

    /// The split receive path: carries out the decoded requests in order, up to a
    /// `Configure` whose derivation is not finished (it and those behind it wait). Their
    /// answers go out as [`Controller::handle_rx`]'s do.
    pub fn carry_out(&mut self, now_us: u64) {
        while self.carry_out_next(now_us) {}
    }

    /// [`Controller::carry_out`] of the oldest decoded request only, if it is ready;
    /// returns whether one was carried out. A board calls it between ticks with the time
    /// of the next tick, the first step that acts on the request (the ATmega2560's main
    /// loop does, one request at a time in the idle time). Its events carry that time and
    /// its answer waits for that step's end, as if it were carried out at the start of
    /// that tick.
    pub fn carry_out_next(&mut self, now_us: u64) -> bool {
        let Some(request) = self.received.pop_ready() else {
            return false;
        };
        let configure = matches!(request.command, Command::Configure(_));
        self.carry_out_request(now_us, request, true);
        if configure {
            // Dropped if the request was refused before its configuration was looked at
            // (a session not open): the next `Configure` is derived afresh.
            let _ = self.received.take_derived();
        }
        true
    }

    /// Whether a decoded request is ready to be carried out ([`Controller::carry_out_next`]).
    pub fn request_ready(&self) -> bool {
        self.received.ready()
    }

    /// Carries out one decoded request; `ahead`: it came through the split receive path, so
    /// a `Configure`'s settings and band were derived beforehand (or why it is refused) and
    /// wait in the queue of decoded requests; else they are derived now.
    fn carry_out_request(
        &mut self,
        now_us: u64,
        request: kneexo_protocol::HostToDevice,
        ahead: bool,
    ) {
        self.supervisor.host_frame(now_us);
        // A hello ends the running session: disarm while its stream is still open, so
        // that the old session sees its end.
        if self.armed && matches!(request.command, Command::Hello { .. }) {
            self.disarm(now_us, Cause::Command);
        }
        match self.endpoint.admit(request, &mut self.outbox) {
            Admission::Hello { accepted } => {
                if accepted {
                    self.supervisor.open_session(now_us);
                    // A new session starts from the defaults (WIRE.md §5), their band
                    // derived beforehand (no soft-float in the hello tick).
                    if self.settings != Settings::DEFAULT {
                        self.apply_settings(Settings::DEFAULT);
                    }
                    self.next_telemetry_us = now_us;
                } else {
                    self.supervisor.close_session();
                }
            }
            Admission::Command {
                request_id,
                command,
            } => self.command(now_us, request_id, command, ahead),
            Admission::Handled => {}
        }
    }

    /// Ends the session as if the host had gone (a served exo's new client): disarms (its
    /// events are the old session's last) and closes the link, so the next frame accepted
    /// is a hello; the watchdog stops. Faults stay latched.
    pub fn end_session(&mut self, now_us: u64) {
        if self.armed {
            self.disarm(now_us, Cause::Command);
        }
        self.endpoint.close(&mut self.outbox);
        self.supervisor.close_session();
    }

    /// One control step on the sample taken at `now_us`; returns the actuators to drive.
    pub fn step(&mut self, now_us: u64, sample: &SensorSample) -> Actuators {
        let derived = derived(&mut self.derived, &self.calibration, &self.settings);
        let (band, ceiling_adc) = (derived.band, derived.ceiling_adc);
        self.sample = *sample;
        if let Some(correction) = &self.correction {
            correction.apply(&mut self.sample);
        }
        let sample = &self.sample;
        let found = self
            .supervisor
            .check(now_us, sample, self.output, &derived.scaling);
        let angles = [
            derived.scaling.angle_counts(sample.angle_counts[0]),
            derived.scaling.angle_counts(sample.angle_counts[1]),
        ];
        let pressure_adc = sample.pressure_adc;
        if let Some(silent_ms) = self
            .supervisor
            .check_watchdog(now_us, self.settings.heartbeat_timeout_us)
        {
            self.outbox
                .event(now_us, EventKind::WatchdogExpired { silent_ms });
            self.latch(now_us, Fault::HeartbeatLost, Cause::Watchdog);
        }
        // Iterating the flags costs ≈ 45 µs on the ATmega2560: only when there is one.
        if !found.is_empty() {
            for fault in found.iter() {
                self.latch(now_us, fault, Cause::Fault);
            }
        }

        if !self.faults.is_empty() {
            for leg in Leg::BOTH {
                if self.faults.contains(angle_fault(leg)) {
                    self.knees[leg.index()].reset();
                }
            }
        }
        crate::detect::update_both(
            &mut self.knees,
            &mut self.knee_states,
            now_us,
            angles,
            &self.settings,
        );

        // The one gate of every output; behind it, the cycle and the bench loop. (Disarming
        // and every latch also put the cycle into its safe phase and the bench word to
        // SAFE: two layers, so the gate is tested on its own, below.)
        let output = if outputs_allowed(self.armed, self.faults) {
            match self.mode {
                Mode::Unassisted => Actuators::SAFE,
                Mode::Assisted => self.assisted(now_us, pressure_adc, &band),
                Mode::Bench => self.bench_output(pressure_adc, ceiling_adc),
            }
        } else {
            Actuators::SAFE
        };
        self.pump.account(now_us, output.pump(), &mut self.outbox);
        self.output = output;

        self.telemetry(now_us);
        self.outbox.end_tick();
        output
    }

    /// Deferred framing (off by default; see [`crate::outbox`]): `handle_rx` and `step` only
    /// queue their messages, numbered and with their room reserved, and the board frames
    /// them into the transmit ring with [`Controller::frame_pending`] between ticks. Off,
    /// the step frames them itself (and what is still queued is framed now).
    pub fn set_deferred_framing(&mut self, on: bool) {
        self.outbox.set_deferred_framing(on);
    }

    /// Frames the oldest queued message into the transmit ring; returns false when nothing
    /// was queued. Under deferred framing the board calls it from its main loop between
    /// ticks (≤ 0.81 ms for a telemetry frame on the ATmega2560, 0.39 ms with `crc-table`,
    /// or a piece at a time, [`Controller::frame_piece`]) and sends
    /// [`Controller::pending_tx`] as usual; framing everything before the next tick gives
    /// the byte stream of framing in the step.
    pub fn frame_pending(&mut self) -> bool {
        self.outbox.frame_pending()
    }

    /// Messages queued for [`Controller::frame_pending`].
    pub fn queued_messages(&self) -> usize {
        self.outbox.queued()
    }

    /// Whether the next [`Controller::frame_piece`] begins a telemetry frame and converts
    /// its readings to wire units: the longest piece of framing (the board's main loop
    /// schedules it on its own time model).
    pub fn next_piece_converts(&self) -> bool {
        self.outbox.next_piece_converts()
    }

    /// One piece of [`Controller::frame_pending`]'s work (`Outbox::frame_piece`): a piece
    /// of the oldest queued message's serialization, or [`crate::outbox::SEAL_CHUNK`] bytes
    /// of its CRC or COBS, ≤ ≈ 110 µs on the ATmega2560, so that a board can frame in
    /// whatever idle time a period leaves; the frame is sent once complete. Returns false
    /// when nothing was queued.
    pub fn frame_piece(&mut self) -> bool {
        self.outbox.frame_piece()
    }

    /// Reports the execution time of the last tick, measured with the board's clock.
    pub fn record_step_time(&mut self, elapsed_us: u32) {
        self.timing.record(elapsed_us);
    }

    /// Bytes waiting to be sent (a contiguous part of the transmit ring).
    pub fn pending_tx(&self) -> &[u8] {
        self.outbox.pending()
    }

    /// Marks `n` bytes of [`Controller::pending_tx`] as sent.
    pub fn consume_tx(&mut self, n: usize) {
        self.outbox.consume(n);
    }

    /// The actuator word of the last step.
    pub fn actuators(&self) -> Actuators {
        self.output
    }

    /// A leg's phase.
    pub fn phase(&self, leg: Leg) -> Phase {
        self.cycle.phase(leg)
    }

    /// The latched faults.
    pub fn faults(&self) -> FaultFlags {
        self.faults
    }

    /// The selected mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether actuation is enabled.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The settings in force.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// The session state of the link.
    pub fn session(&self) -> Session {
        self.endpoint.session()
    }

    /// A knee as the last step saw it.
    pub fn knee(&self, leg: Leg) -> KneeState {
        self.knee_states[leg.index()]
    }

    /// The last sample in SI units (computed on request; the step works in counts).
    pub fn measurements(&self) -> Measurements {
        match self.derived {
            Some(d) => d.scaling,
            None => Scaling::new(&self.calibration),
        }
        .measure(&self.sample)
    }

    /// The last sample, corrected by the calibration when the device holds a valid one.
    pub fn sample(&self) -> SensorSample {
        self.sample
    }

    /// Total pump-on time since boot up to `now_us`, ms.
    pub fn pump_on_total_ms(&self, now_us: u64) -> u32 {
        self.pump.on_total_ms(now_us)
    }

    /// Worst step time and overruns.
    pub fn timing(&self) -> StepTiming {
        self.timing
    }

    /// Starts the step-time accounting again, as at boot (a board's test build measures one
    /// stretch of ticks with it).
    pub fn restart_step_timing(&mut self) {
        self.timing = StepTiming::new();
    }

    /// Ticks on which a due telemetry frame waited for room in the transmit ring (the link
    /// is slower than the stream); such a sample is not sent and not lost (no `seq` gap).
    pub fn telemetry_deferred(&self) -> u32 {
        self.outbox.telemetry_deferred()
    }

    fn assisted(&mut self, now_us: u64, pressure_adc: u16, band: &PressureBand) -> Actuators {
        let out = self.cycle.update(
            now_us,
            &self.knee_states,
            pressure_adc,
            band,
            &self.settings,
            &mut self.outbox,
        );
        let request = out.charging && pump::may_pump(out.valves);
        let on = self.pump.regulate(now_us, request, pressure_adc, band);
        pump::drive(out.valves, on)
    }

    fn bench_output(&mut self, pressure_adc: u16, ceiling_adc: u16) -> Actuators {
        if self.bench.pump() && pressure_adc >= ceiling_adc {
            self.bench = self.bench.with_pump(false);
        }
        self.bench
    }

    fn latch(&mut self, now_us: u64, fault: Fault, cause: Cause) {
        if !self.faults.contains(fault) {
            self.faults = self.faults.with(fault);
            self.outbox.event(now_us, EventKind::FaultRaised { fault });
        }
        if self.armed {
            self.disarm(now_us, cause);
        }
    }

    fn disarm(&mut self, now_us: u64, cause: Cause) {
        self.armed = false;
        self.bench = Actuators::SAFE;
        self.outbox
            .event(now_us, EventKind::ArmChanged { armed: false });
        self.cycle.to_safe(cause, now_us, &mut self.outbox);
    }

    /// Out of line: commands are rare, and inlined into the board's loop they made it too
    /// long for the AVR's relative jumps (the probe no longer linked).
    #[inline(never)]
    fn command(&mut self, now_us: u64, request_id: u16, command: Command, ahead: bool) {
        let result = match command {
            Command::Hello { .. } | Command::Heartbeat => return,
            Command::Ping { nonce } => {
                self.outbox.answer(Answer::Pong { request_id, nonce });
                return;
            }
            Command::SetMode(mode) => self.set_mode(now_us, mode),
            Command::Configure(config) => self.configure(now_us, config, ahead),
            Command::Arm => self.arm(now_us),
            Command::Disarm => {
                if self.armed {
                    self.disarm(now_us, Cause::Command);
                }
                Ok(())
            }
            Command::EmergencyStop => {
                self.latch(now_us, Fault::EmergencyStop, Cause::EmergencyStop);
                Ok(())
            }
            Command::ClearFault => self.clear_faults(now_us),
            Command::Bench { actuators } => self.bench_command(actuators),
            Command::ReadCalibration => {
                let len = calibration_len(&self.stored) as u8;
                self.outbox.answer(Answer::Calibration { request_id, len });
                return;
            }
            Command::WriteCalibration(record) => self.write_calibration(record),
            Command::ReadConfig => {
                let len = config_len(&self.settings.config()) as u8;
                self.outbox.answer(Answer::Config { request_id, len });
                return;
            }
        };
        self.outbox.answer(match result {
            Ok(()) => Answer::Ack { request_id },
            Err(reason) => Answer::Nack { request_id, reason },
        });
    }

    fn set_mode(&mut self, now_us: u64, mode: Mode) -> Result<(), NackReason> {
        if self.armed {
            return Err(NackReason::NotDisarmed);
        }
        if mode != self.mode {
            let from = core::mem::replace(&mut self.mode, mode);
            self.outbox
                .event(now_us, EventKind::ModeChanged { from, to: mode });
        }
        Ok(())
    }

    /// `ahead`: the configuration's settings and band were derived between ticks (the split
    /// receive path), else they are derived here; the same values either way.
    fn configure(
        &mut self,
        now_us: u64,
        config: kneexo_protocol::Config,
        ahead: bool,
    ) -> Result<(), NackReason> {
        // Taken before anything can refuse it, so that it never serves a later one.
        let derived = if ahead {
            self.received.take_derived()
        } else {
            None
        };
        if self.armed {
            return Err(NackReason::NotDisarmed);
        }
        match derived {
            Some(result) => {
                let (settings, band) = result?;
                self.settings = settings;
                if let Some(slot) = &mut self.derived {
                    slot.band = band;
                }
                self.outbox.set_config(settings.config());
            }
            None => self.apply_settings(Settings::new(config)?),
        }
        self.next_telemetry_us = now_us;
        Ok(())
    }

    /// Puts validated settings in force (the pressure band follows; configuration answers
    /// carry them).
    fn apply_settings(&mut self, settings: Settings) {
        self.settings = settings;
        if let Some(derived) = &mut self.derived {
            derived.band = if settings == Settings::DEFAULT {
                derived.default_band
            } else {
                PressureBand::new(&self.settings, &derived.scaling)
            };
        }
        self.outbox.set_config(settings.config());
    }

    fn write_calibration(&mut self, record: CalibrationRecord) -> Result<(), NackReason> {
        if self.armed {
            return Err(NackReason::NotDisarmed);
        }
        if !record.is_valid() {
            return Err(NackReason::InvalidValue);
        }
        if self.stored != StoredCalibration::Valid(record) {
            self.stored = StoredCalibration::Valid(record);
            self.correction = Some(Correction::new(&record));
            self.supervisor.rezero();
            for knee in &mut self.knees {
                knee.reset();
            }
            self.outbox.set_calibration(self.stored);
            if let Some(store) = self.store {
                store(&record);
            }
        }
        Ok(())
    }

    fn arm(&mut self, now_us: u64) -> Result<(), NackReason> {
        if self.stored.record().is_none() {
            return Err(NackReason::NotCalibrated);
        }
        if !self.faults.is_empty() {
            return Err(NackReason::FaultLatched);
        }
        if !self.armed {
            self.armed = true;
            self.outbox
                .event(now_us, EventKind::ArmChanged { armed: true });
            self.cycle.arm(self.mode, now_us, &mut self.outbox);
        }
        Ok(())
    }

    fn clear_faults(&mut self, now_us: u64) -> Result<(), NackReason> {
        let present = self.supervisor.present();
        for fault in self.faults.iter() {
            if !present.contains(fault) {
                self.faults = self.faults.without(fault);
                self.outbox.event(now_us, EventKind::FaultCleared { fault });
            }
        }
        if self.faults.is_empty() {
            Ok(())
        } else if self.faults == FaultFlags::NONE.with(Fault::HeartbeatLost)
            && self.supervisor.heartbeat_not_resumed()
        {
            Err(NackReason::HeartbeatNotResumed)
        } else {
            Err(NackReason::FaultPersists)
        }
    }

    fn bench_command(&mut self, actuators: Actuators) -> Result<(), NackReason> {
        if self.mode != Mode::Bench {
            return Err(NackReason::WrongMode);
        }
        if !self.faults.is_empty() {
            return Err(NackReason::FaultLatched);
        }
        if !self.armed {
            return Err(NackReason::NotArmed);
        }
        let ceiling_adc = derived(&mut self.derived, &self.calibration, &self.settings).ceiling_adc;
        if actuators.pump() && self.sample.pressure_adc >= ceiling_adc {
            return Err(NackReason::AboveCeiling);
        }
        self.bench = actuators;
        Ok(())
    }

    fn telemetry(&mut self, now_us: u64) {
        let period = self.settings.telemetry_period_us;
        if !self.outbox.is_open() || period == 0 {
            return;
        }
        // Phase, mode, armed and faults change only with an event (see the module notes).
        self.change_due |= self.outbox.take_event_noted() || self.output != self.shown_actuators;
        if !self.change_due && now_us < self.next_telemetry_us {
            return;
        }
        if !self.outbox.telemetry_ready() {
            // The link is behind: try again next tick, with a fresh sample.
            self.outbox.defer_telemetry();
            return;
        }
        let wire = derived(&mut self.derived, &self.calibration, &self.settings)
            .scaling
            .wire();
        let link = self.endpoint.counters(&self.outbox);
        // A sensor whose reading is unusable (the supervisor's present sensor faults:
        // encoder not answering or out of range, ADC outside the electrical window) shows
        // as "no reading".
        let unread = self.supervisor.present();
        // Written in place into the outbox's slot (no copy of the 49-byte value); the
        // pattern names every field, so none can be left stale.
        let fill = |t: &mut Telemetry, kept: &mut crate::measure::Readings| {
            let Telemetry {
                time_us,
                legs,
                manifold_pressure_pa,
                actuators,
                mode,
                armed,
                faults,
                worst_step_us,
                mean_step_us: mean,
                overruns,
                link: link_counters,
            } = t;
            for (i, leg) in legs.iter_mut().enumerate() {
                let side = Leg::BOTH[i];
                let angle_read = !unread.contains(angle_fault(side));
                *leg = LegTelemetry {
                    knee_angle_mrad: if angle_read {
                        self.knee_states[i].angle_counts
                    } else {
                        NO_READING
                    },
                    // The velocity itself goes to `velocities` (`WireScaling::convert`).
                    knee_velocity_mrad_s: if angle_read { 0 } else { NO_READING },
                    cylinder_force_dn: if unread.contains(force_fault(side)) {
                        NO_READING
                    } else {
                        self.sample.force_adc[i].min(kneexo_protocol::sensor::ADC_MAX) as i16
                    },
                    phase: self.cycle.phase(side),
                };
                kept.velocities[i] = self.knee_states[i].velocity;
            }
            *time_us = now_us;
            *manifold_pressure_pa = if unread.contains(Fault::PressureSensor) {
                crate::measure::RAW_NO_READING_PA
            } else {
                self.sample.pressure_adc as u32
            };
            *actuators = self.output;
            *mode = self.mode;
            *armed = self.armed;
            *faults = self.faults;
            *worst_step_us = self.timing.worst_us().min(u16::MAX as u32) as u16;
            // Divided when framed (`WireScaling::convert`).
            *mean = 0;
            kept.mean = self.timing.mean();
            *overruns = self.timing.overruns();
            *link_counters = link;
        };
        if self.outbox.telemetry_readings_with(wire, fill) {
            self.timing.restart_mean();
            self.shown_actuators = self.output;
            self.change_due = false;
            self.next_telemetry_us = now_us + period;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::outputs_allowed;
    use kneexo_protocol::{Fault, FaultFlags};

    #[test]
    fn outputs_are_allowed_only_armed_with_no_fault_latched() {
        let one = FaultFlags::NONE.with(Fault::PressureSensor);
        let two = one.with(Fault::EmergencyStop);
        // Armed, faults latched, energised allowed.
        let table = [
            (false, FaultFlags::NONE, false),
            (true, FaultFlags::NONE, true),
            (true, one, false),
            (true, two, false),
            (false, one, false),
            (false, two, false),
        ];
        for (armed, faults, allowed) in table {
            assert_eq!(
                outputs_allowed(armed, faults),
                allowed,
                "{armed} {faults:?}"
            );
        }
    }
}
