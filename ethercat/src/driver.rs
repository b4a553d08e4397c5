//! [`EthercatHardware`]: three CiA 402 drives in cyclic synchronous torque mode (CST, mode
//! 10) through `ethercrab`, as [`Hardware`].
//!
//! Start-up ([`EthercatHardware::open`], before the loop): the frame pump ([`super::txrx`])
//! on its own thread (pinned to `realtime.plant_core`, SCHED_FIFO
//! `hardware.ethercat.txrx_priority`); discovery (`init_single_group`: the bus to PRE-OP); for
//! each axis, what real drives vary in is read rather than assumed ([`super::setup`]):
//! - the device type 0x1000 (profile 402), a CoE mailbox, CST in 0x6502 when it has one;
//! - the PDOs: the driver's own mapping (RxPDO 0x1600: controlword 0x6040, target torque
//!   0x6071, modes of operation 0x6060; TxPDO 0x1A00: statusword 0x6041, position actual
//!   0x6064, velocity actual 0x606C, torque actual 0x6077; assigned by 0x1C12 / 0x1C13) when
//!   the drive takes it, else the drive's own, its objects found wherever they are
//!   ([`super::pdo::ProcessLayout`]); refused only when a needed one is missing, named;
//! - mode 10 (0x6060); the rated torque 0x6076 read and checked against `rated_torque_mnm`
//!   (written only with `write_rated_torque`); the torque limit to 0x6072, else 0x60E0/0x60E1,
//!   else none with a warning (`torque_limit_object` forces one);
//! - the synchronisation ([`super::sync`]): SYNC0 and SYNC1, SYNC0 only, or SM-synchronous,
//!   configured or from the drives' SII; with DC the clocks are put on the host's
//!   ([`align_dc_to_host`]) and a drive whose clock or SYNC0 does not run is refused.
//!
//! Then PRE-OP -> SAFE-OP -> OP requested. [`Hardware::enable`] switches the drives on
//! (Switched on: no torque, the brakes hold) and keeps the bus cycling one frame per period
//! until [`ENABLE_LEAD_PERIODS`] before the first sampling instant, then enables operation
//! with zero torque. Every start-up error names the drive: position, name, vendor, product
//! ([`DriveId`]).
//!
//! The cycle, two frames per period (LRW of the process data, the DC reference time, the AL
//! states):
//! - [`Hardware::read`] at `t_k` ([`delta_core::config::ethercat_aligned_t0`]): the inputs
//!   the drives latched just before (SYNC1, SYNC0, or the frame's passage). The reading is
//!   dated by counting latches ([`date_reading`]): a frame that came back after later
//!   latches carries later inputs, and the loop publishes them as the sample of their own
//!   period; a date is never later than the frame's return.
//! - [`Hardware::write`], when the gated torque arrives: the target torque (per mille of
//!   rated, [`units`]) in a frame of its own, which the drives apply at the next SYNC0 (or at
//!   once, SM-synchronous).
//!
//! Every frame is checked: a wrong working counter, a lost frame, a drive's fault bit, a
//! drive that leaves Operation enabled, or the bus leaving OP sets a bit of
//! [`Status::fault_code`] (latched; [`fault`]), which the loop turns into
//! `SENSOR_FLAG_HARDWARE_FAULT`. [`Hardware::torque_off`] (the plant's watchdog): zero torque
//! and a quick stop. [`Hardware::disable`] (every exit path, and `Drop`): quick stop, then
//! disable voltage ([`cia402::Shutdown`]), one frame per period; then the faults are told
//! drive by drive with their error code 0x603F ([`super::identity::error_code_text`]), and
//! the bus is sent back to PRE-OP.

use std::time::{Duration, Instant};

use delta_core::Vector3;
use delta_core::config::{EthercatConfig, StackConfig};
use ethercrab::{MainDevice, RegisterAddress};
use futures_lite::future::block_on;

use super::bus::{Axis, Bus};
pub use super::bus::{MAX_SUBDEVICES, MODE_CST, PDI_LEN, PROFILE_402, expected_wkc};
use super::cia402::{self, Controlword, Drive, Shutdown, ShutdownPhase, State, Target};
use super::error::EthercatError;
use super::identity::{DriveId, error_code_text};
use super::link::{Carrier, FrameKind, FrameLoss};
use super::pdo::{DriveInputs, ProcessLayout};
use super::probe;
use super::startup;
use super::sync::Timing;
use super::txrx;
use super::units::AxisScale;
use delta_core::hardware::{Hardware, Limits, Reading, Status};

pub use super::pdo::{RXPDO_ENTRIES, TXPDO_ENTRIES};

/// Bytes of the outputs of the driver's own mapping (controlword u16, target torque i16, mode i8).
pub const RXPDO_LEN: usize = 5;
/// Bytes of the inputs of the driver's own mapping (statusword u16, position i32, velocity
/// i32, torque i16).
pub const TXPDO_LEN: usize = 12;
/// Periods before the first sampling instant at which [`Hardware::enable`] enables operation
/// (the drives are then in Operation enabled, with zero torque, by the first sample).
pub const ENABLE_LEAD_PERIODS: u64 = 2;
/// The bits of [`Status::fault_code`] (latched: once set, set for the rest of the run).
pub mod fault {
    /// Bits 0-2: the axis's drive reports a fault (statusword bit 3).
    pub const DRIVE_FAULT_AXIS0: u32 = 1 << 0;
    /// Bits 4-6: the axis's drive left Operation enabled after the enable.
    pub const LEFT_OPERATION_AXIS0: u32 = 1 << 4;
    /// The working counter of the process data was not the expected one.
    pub const WORKING_COUNTER: u32 = 1 << 8;
    /// Frames were lost (not back within `hardware.ethercat.frame_timeout_us`) in
    /// `safety.max_consecutive_misses` periods in a row ([`crate::link::FrameLoss`]).
    pub const FRAME_LOST: u32 = 1 << 9;
    /// A drive's EtherCAT state left OP.
    pub const LEFT_OP: u32 = 1 << 10;
    /// A frame was lost and the interface reports no carrier: the link is dead
    /// ([`crate::link::Carrier`]).
    pub const LINK_DOWN: u32 = 1 << 11;
}

/// Encodes the outputs of the driver's own mapping (little endian, in mapping order).
pub fn outputs_bytes(controlword: u16, torque_permille: i16, mode: i8) -> [u8; RXPDO_LEN] {
    let mut out = [0u8; RXPDO_LEN];
    ProcessLayout::standard().encode(&mut out, controlword, torque_permille, mode);
    out
}

/// Three CiA 402 drives on EtherCAT (module docs).
pub struct EthercatHardware {
    maindevice: &'static MainDevice<'static>,
    bus: Bus,
    axes: [Axis; 3],
    /// The drives, named as the messages name them.
    ids: [DriveId; 3],
    /// Where each drive's objects are in its process data.
    layouts: [ProcessLayout; 3],
    drives: [Drive; 3],
    states: [State; 3],
    /// Each drive's EtherCAT state, as of the last frame.
    al_states: [ethercrab::SubDeviceState; 3],
    /// The inputs of the last frame.
    inputs: [DriveInputs; 3],
    /// The drives taking part in the enable (all but for `supervisor ethercat check`).
    active: [bool; 3],
    torque_permille: [i16; 3],
    /// The target torques of the last frame that came back (the drives have them), per mille.
    delivered_permille: [i16; 3],
    reading: Reading,
    /// The drives' torque actual (0x6077) of the last frame, joint N m.
    torque_actual_nm: Vector3<f64>,
    fault_code: u32,
    expected_wkc: u16,
    enabled: bool,
    disabled: bool,
    saturated: bool,
    period: Duration,
    /// A cyclic frame not back within this is lost: a missed cycle for its period
    /// (`hardware.ethercat.frame_timeout_us`; [`super::link`]).
    frame_timeout: Duration,
    /// The periods with a lost frame.
    loss: FrameLoss,
    /// `safety.max_consecutive_misses`: periods in a row with a lost frame that latch the fault.
    loss_limit: u32,
    /// The interface's carrier, read when a frame was lost.
    carrier: Carrier,
    enable_timeout: Duration,
    /// `hardware.ethercat.fault_reset_at_start`: the operator asked for one fault reset of the
    /// drives found in Fault at this start.
    fault_reset_at_start: bool,
    shutdown_cycles: u32,
    limits: Limits,
    /// The synchronisation that runs, and its description for the exit line.
    timing: Timing,
    timing_text: String,
    /// Largest time from the input latch to the sampling frame that read it, ns: the
    /// loop's phase against the drives' (`input_latch_lead_us` plus the frame's own time, and
    /// the stalls).
    pub max_latch_to_sample_ns: u64,
    /// The latch instant (DC system time) whose inputs the last frame carried, and the DC
    /// time at which that frame passed the reference clock, ns; none if it was lost or no
    /// drive has a clock.
    frame_latch_sys_ns: Option<(u64, u64)>,
    /// The drives latch their inputs this long after each SYNC0 (none: as the frame passes).
    latch_after_sync0_ns: Option<u64>,
    /// The last reading's latch instant (DC system time) and its time on the loop's clock,
    /// ns: the latches counted from it date the next reading ([`Hardware::read`]).
    latch_anchor: Option<(u64, u64)>,
    /// Readings that came from a later latch than the one asked for (a frame back late).
    pub late_latches: u64,
    /// Readings whose latch count would have dated them after the frame's return: the DC
    /// clock ran away from the host's, and the date was held to the return.
    pub dates_held: u64,
}

impl core::fmt::Debug for EthercatHardware {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EthercatHardware")
            .field("states", &self.states)
            .field("fault_code", &self.fault_code)
            .field("timing", &self.timing)
            .finish_non_exhaustive()
    }
}

impl EthercatHardware {
    /// Discovers and configures the drives of `cfg.hardware.ethercat` up to OP requested
    /// (module docs; the steps: [`crate::startup::start`]). Allocates; before the loop.
    pub fn open(cfg: &StackConfig) -> Result<Self, EthercatError> {
        let started = startup::start(cfg)?;
        Ok(Self::in_op_requested(cfg, started))
    }

    /// The driver of a bus that [`startup::start`] brought to OP requested: every output byte
    /// zero (a drive's own mapping may carry set-points the driver does not use), then the
    /// driver's objects with the drives' voltage disabled.
    fn in_op_requested(cfg: &StackConfig, st: startup::Started) -> Self {
        let e = &cfg.hardware.ethercat;
        let tau_max_nm = st.axes.map(|a| a.scale.max_joint_torque_nm());
        let shutdown_cycles = (e.shutdown_step_ms * 1_000_000 / cfg.run.period_ns).max(1) as u32;
        let mut hw = Self {
            maindevice: st.md,
            bus: st.bus,
            axes: st.axes,
            ids: st.ids,
            layouts: st.layouts,
            drives: [Drive::new(); 3],
            states: [State::NotReadyToSwitchOn; 3],
            al_states: [ethercrab::SubDeviceState::None; 3],
            inputs: [DriveInputs::default(); 3],
            active: [true; 3],
            torque_permille: [0; 3],
            delivered_permille: [0; 3],
            reading: Reading {
                q_rad: Vector3::zeros(),
                tau_applied_nm: Vector3::zeros(),
                t_valid_ns: 0,
            },
            torque_actual_nm: Vector3::zeros(),
            fault_code: 0,
            expected_wkc: st.expected_wkc,
            enabled: false,
            disabled: false,
            saturated: false,
            period: Duration::from_nanos(cfg.run.period_ns),
            frame_timeout: Duration::from_micros(e.frame_timeout_us),
            loss: FrameLoss::new(cfg.safety.max_consecutive_misses),
            loss_limit: cfg.safety.max_consecutive_misses,
            carrier: Carrier::open(&e.interface),
            enable_timeout: Duration::from_millis(e.enable_timeout_ms),
            fault_reset_at_start: e.fault_reset_at_start,
            shutdown_cycles,
            limits: Limits {
                tau_max_nm,
                q_min_rad: cfg.plant.q_min_rad,
                q_max_rad: cfg.plant.q_max_rad,
            },
            timing: st.timing,
            timing_text: st.timing_text,
            max_latch_to_sample_ns: 0,
            frame_latch_sys_ns: None,
            latch_after_sync0_ns: st.latch_after_sync0_ns,
            latch_anchor: None,
            late_latches: 0,
            dates_held: 0,
        };
        let md = hw.md();
        for i in 0..3 {
            if let Ok(sd) = hw.bus.subdevice(md, hw.axes[i].index) {
                sd.outputs_raw_mut().fill(0);
            }
        }
        hw.write_outputs(Controlword::DisableVoltage);
        hw
    }

    fn md(&self) -> &'static MainDevice<'static> {
        self.maindevice
    }

    /// The drives' torque actual (0x6077) of the last frame, joint N m (zero for a drive that
    /// does not map it: [`EthercatHardware::torque_actual_mapped`]).
    pub fn torque_actual_nm(&self) -> Vector3<f64> {
        self.torque_actual_nm
    }

    /// Whether each axis's drive maps its torque actual 0x6077.
    pub fn torque_actual_mapped(&self) -> [bool; 3] {
        self.layouts.map(|l| l.torque_actual.is_some())
    }

    /// The drives' states as of the last frame.
    pub fn states(&self) -> [State; 3] {
        self.states
    }

    /// The drives' inputs of the last frame (raw: counts, counts/s, per mille).
    pub fn inputs(&self) -> [DriveInputs; 3] {
        self.inputs
    }

    /// The axes' drives, named.
    pub fn ids(&self) -> &[DriveId; 3] {
        &self.ids
    }

    /// The axes' scales.
    pub fn scales(&self) -> [AxisScale; 3] {
        self.axes.map(|a| a.scale)
    }

    /// The synchronisation that runs.
    pub fn timing(&self) -> Timing {
        self.timing
    }

    /// Takes part in [`Hardware::enable`] only the axes of `active` (the others stay
    /// disabled, with zero torque, and are not watched for leaving Operation enabled): the
    /// one-axis check of `supervisor ethercat check`. Before `enable`.
    pub fn set_active(&mut self, active: [bool; 3]) {
        self.active = active;
    }

    /// Puts the controlword `cmd` (for every drive) and the held torques in the outputs.
    fn write_outputs(&mut self, cmd: Controlword) {
        self.write_outputs_each([cmd; 3]);
    }

    fn write_outputs_each(&mut self, cmds: [Controlword; 3]) {
        let md = self.md();
        for (i, axis) in self.axes.iter().enumerate() {
            if let Ok(sd) = self.bus.subdevice(md, axis.index) {
                let mut out = sd.outputs_raw_mut();
                self.layouts[i].encode(&mut out, cmds[i].bits(), self.torque_permille[i], MODE_CST);
            }
        }
    }

    /// One frame: sends the outputs, reads the inputs, checks the working counter and the
    /// states; true when it came back in time. Never allocates; a lost frame keeps the last
    /// reading and the outputs (they go out again with the next frame).
    ///
    /// The frame has `frame_timeout` to come back; then it is lost, and `kind` says what the
    /// period loses ([`super::link`]): a missed cycle, not a fault, unless the link is dead or
    /// frames were lost in `safety.max_consecutive_misses` periods in a row. It is not sent
    /// again: the next period's frame is the resend. This deadline is the cycle's own, not
    /// ethercrab's PDU timeout, which is the start-up one (`startup_frame_timeout_ms`, with
    /// `frame_retries` resends): the frame that missed it is dropped (ethercrab frees its
    /// slot; a reply that comes later is a stray one, counted by the frame pump).
    fn exchange(&mut self, kind: FrameKind) -> bool {
        let md = self.md();
        let frame = async { Some(self.bus.tx_rx(md).await) };
        let deadline = async {
            async_io::Timer::after(self.frame_timeout).await;
            None
        };
        // `or` polls the frame first: a reply there at the deadline is taken.
        let reply = block_on(futures_lite::future::or(frame, deadline));
        match reply {
            None | Some(Err(_)) => {
                self.frame_latch_sys_ns = None;
                if self.loss.lost(kind) {
                    self.fault_code |= fault::FRAME_LOST;
                }
                if !self.carrier.is_up() {
                    self.fault_code |= fault::LINK_DOWN;
                }
                false
            }
            Some(Ok(resp)) => {
                // The drives latch their inputs at SYNC1 (SYNC0 without it; as the frame passes
                // SM-synchronous): this frame carries those of the last latch before it passed
                // the reference clock.
                let period_ns = self.period.as_nanos() as u64;
                self.frame_latch_sys_ns = resp.extra.and_then(|dc_time_ns| {
                    let latch = match self.latch_after_sync0_ns {
                        Some(after) => last_sync1_sys_ns(dc_time_ns, period_ns, after)?,
                        None => dc_time_ns,
                    };
                    Some((latch, dc_time_ns))
                });
                if resp.working_counter != self.expected_wkc {
                    self.fault_code |= fault::WORKING_COUNTER;
                }
                if self.enabled && !resp.all_op() {
                    self.fault_code |= fault::LEFT_OP;
                }
                for (i, axis) in self.axes.iter().enumerate() {
                    self.al_states[i] = resp
                        .subdevice_states
                        .get(axis.index)
                        .copied()
                        .unwrap_or(ethercrab::SubDeviceState::None);
                }
                let mut q = self.reading.q_rad;
                for (i, axis) in self.axes.iter().enumerate() {
                    let Ok(sd) = self.bus.subdevice(md, axis.index) else {
                        continue;
                    };
                    let Some(inp) = self.layouts[i].decode(&sd.inputs_raw()) else {
                        continue;
                    };
                    self.inputs[i] = inp;
                    let state = State::from_statusword(inp.statusword);
                    self.states[i] = state;
                    if state.is_fault() {
                        self.fault_code |= fault::DRIVE_FAULT_AXIS0 << i;
                    }
                    if self.enabled && self.active[i] && state != State::OperationEnabled {
                        self.fault_code |= fault::LEFT_OPERATION_AXIS0 << i;
                    }
                    q[i] = axis.scale.counts_to_rad(inp.position);
                    self.torque_actual_nm[i] = axis.scale.permille_to_nm(inp.torque.unwrap_or(0));
                }
                self.reading.q_rad = q;
                // This frame carried the outputs: the drives have them.
                self.delivered_permille = self.torque_permille;
                true
            }
        }
    }

    /// The error of the first drive that is not in OP, with its state and AL status code
    /// (read now; start-up only).
    fn not_op_error(&self, waited: Duration) -> Option<EthercatError> {
        let md = self.md();
        let (i, axis) = self
            .axes
            .iter()
            .enumerate()
            .find(|(i, _)| self.al_states[*i] != ethercrab::SubDeviceState::Op)?;
        // ethercrab reports a drive with the AL error indication as an error that carries
        // the AL status code.
        let al_status = match self.bus.subdevice(md, axis.index) {
            Ok(sd) => match block_on(sd.status()) {
                Ok((_, code)) => code.to_string(),
                Err(ethercrab::error::Error::SubDevice(code)) => code.to_string(),
                Err(e) => format!("not readable: {e}"),
            },
            Err(e) => format!("not readable: {e}"),
        };
        Some(EthercatError::NotOp {
            drive: self.ids[i].clone(),
            timeout_ms: waited.as_millis() as u64,
            state: self.al_states[i].to_string(),
            al_status,
        })
    }

    /// Axis `i`'s error code 0x603F, with its meaning: from its process data if mapped, else
    /// by SDO (off the loop only: blocks on the mailbox).
    pub fn error_code_text(&self, i: usize) -> String {
        if let Some(code) = self.inputs[i].error_code {
            return error_code_text(code);
        }
        match self.bus.subdevice(self.md(), self.axes[i].index) {
            Ok(sd) => match block_on(sd.sdo_read::<u16>(0x603F, 0)) {
                Ok(code) => error_code_text(code),
                Err(e) if probe::is_absent(&e) => "unknown (the drive has no 0x603F)".to_string(),
                Err(e) => format!("not readable (SDO 0x603F: {e})"),
            },
            Err(e) => format!("not readable ({e})"),
        }
    }

    /// What the latched fault code says, drive by drive (off the loop: the error codes are
    /// read by SDO when not mapped). Empty without a fault.
    pub fn describe_fault(&self) -> Vec<String> {
        let code = self.fault_code;
        let mut out = Vec::new();
        for i in 0..3 {
            let id = &self.ids[i];
            if code & (fault::DRIVE_FAULT_AXIS0 << i) != 0 {
                out.push(format!(
                    "{id} (axis {i}) reports a fault (statusword {:#06x}): error code 0x603F = {}",
                    self.inputs[i].statusword,
                    self.error_code_text(i)
                ));
            }
            if code & (fault::LEFT_OPERATION_AXIS0 << i) != 0 {
                out.push(format!(
                    "{id} (axis {i}) left Operation enabled (now {:?}, EtherCAT state {})",
                    self.states[i], self.al_states[i]
                ));
            }
        }
        if code & fault::WORKING_COUNTER != 0 {
            out.push(format!(
                "a frame's working counter was not {} (a drive missing from the process data)",
                self.expected_wkc
            ));
        }
        if code & fault::LINK_DOWN != 0 {
            out.push(format!(
                "the link is down: a frame was lost (not back within {} us) and the interface \
                 reports no carrier (a cable, the first drive's power, its port)",
                self.frame_timeout.as_micros(),
            ));
        }
        if code & fault::FRAME_LOST != 0 {
            out.push(format!(
                "frames were lost (not back within {} us) in {} periods in a row \
                 (safety.max_consecutive_misses); {}",
                self.frame_timeout.as_micros(),
                self.loss.longest_run,
                self.loss_text(),
            ));
        }
        if code & fault::LEFT_OP != 0 {
            let states: Vec<String> = (0..3)
                .map(|i| format!("{}: {}", self.ids[i], self.al_states[i]))
                .collect();
            out.push(format!("the bus left OP ({})", states.join(", ")));
        }
        out
    }

    /// The frames lost, for the exit line and the fault text.
    fn loss_text(&self) -> String {
        format!(
            "{} sampling frames lost (periods without a reading), {} torque frames lost (torques \
             a period late), longest run {} periods",
            self.loss.sampling_lost, self.loss.torque_lost, self.loss.longest_run
        )
    }

    /// Drives the state machines one step from the last states and writes the commands.
    fn step_drives(&mut self) {
        let cmds = [0, 1, 2].map(|i| self.drives[i].step(self.states[i]));
        self.write_outputs_each(cmds);
    }

    /// Quick stop, then disable voltage, of every drive, one frame per period (at most
    /// `shutdown_step_ms` each); the drives are no longer watched for leaving Operation
    /// enabled. [`Hardware::enable`] may enable them again (`supervisor ethercat check`, axis
    /// after axis).
    pub fn shutdown_drives(&mut self) {
        self.enabled = false;
        self.torque_permille = [0; 3];
        let mut seq = Shutdown::new(self.shutdown_cycles);
        while seq.phase() != ShutdownPhase::Done {
            let t = Instant::now();
            self.write_outputs(seq.command());
            self.exchange(FrameKind::Torque);
            seq.observe(&self.states);
            std::thread::sleep(self.period.saturating_sub(t.elapsed()));
        }
        self.write_outputs(cia402::Controlword::DisableVoltage);
        self.exchange(FrameKind::Torque);
    }

    /// Requests PRE-OP of every drive after the shutdown (a real drive left in OP without
    /// frames trips its watchdog); waits at most `shutdown_step_ms` for it.
    fn leave_op(&mut self) {
        let md = self.md();
        let lost = self.fault_code & (fault::FRAME_LOST | fault::LINK_DOWN) != 0;
        let pre_op = u16::from(u8::from(ethercrab::SubDeviceState::PreOp));
        for axis in &self.axes {
            if let Ok(sd) = self.bus.subdevice(md, axis.index) {
                let _ = block_on(sd.register_write(RegisterAddress::AlControl, pre_op));
                if lost {
                    // A dead link: one try each, no waiting.
                    continue;
                }
            }
        }
        if lost {
            return;
        }
        let until = Instant::now() + self.period * self.shutdown_cycles;
        while Instant::now() < until {
            let all = self.axes.iter().all(|axis| {
                self.bus.subdevice(md, axis.index).is_ok_and(|sd| {
                    block_on(sd.status()).is_ok_and(|(s, _)| s == ethercrab::SubDeviceState::PreOp)
                })
            });
            if all {
                return;
            }
            std::thread::sleep(self.period);
        }
    }
}

/// A reading's date ([`date_reading`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dated {
    /// The reading's time on the loop's clock, ns.
    pub t_valid_ns: u64,
    /// The anchor for the next reading: its latch (DC system time) and its time, ns.
    pub anchor: Option<(u64, u64)>,
    /// The latches counted would have dated it later than the frame's return (`now_ns`): the
    /// DC clock ran away from the host's; the date was held to the last sampling instant
    /// before the return, and the anchor moved there.
    pub held: bool,
}

/// The time of a reading asked for at `t_sample_ns` whose frame came back at `now_ns` and
/// carried the inputs latched at `latch_sys_ns` (DC system time; none: the frame was lost, or
/// no drive has a clock), dated by the latches since the last reading's (`anchor`: its latch
/// and its time on the loop's clock).
///
/// One latch since the last reading: `t_sample_ns` itself (the loop's sampling instants follow
/// the latches); `n`: `n - 1` periods later, a frame that came back after later ones. No latch
/// (the same inputs again) or no anchor (the first reading, a lost frame): `t_sample_ns` (a
/// lost frame keeps the anchor). Counting latches keeps the drift between the DC clock and
/// the host's out of the date. The date never runs away from the period it was taken in: it
/// is at least `t_sample_ns` and at most the last sampling instant before `now_ns` (inputs
/// cannot come from after the frame's return), whatever the DC clock did.
pub fn date_reading(
    anchor: Option<(u64, u64)>,
    latch_sys_ns: Option<u64>,
    t_sample_ns: u64,
    period_ns: u64,
    now_ns: u64,
) -> Dated {
    let period_ns = period_ns.max(1);
    let Some(latch) = latch_sys_ns else {
        return Dated {
            t_valid_ns: t_sample_ns,
            anchor,
            held: false,
        };
    };
    let counted = match anchor {
        Some((prev_sys, prev_ns)) if latch >= prev_sys => {
            let latches = (latch - prev_sys).saturating_add(period_ns / 2) / period_ns;
            prev_ns
                .saturating_add(latches.saturating_mul(period_ns))
                .max(t_sample_ns)
        }
        _ => t_sample_ns,
    };
    let latest = t_sample_ns + now_ns.saturating_sub(t_sample_ns) / period_ns * period_ns;
    let t_valid_ns = counted.min(latest);
    Dated {
        t_valid_ns,
        anchor: Some((latch, t_valid_ns)),
        held: counted > latest,
    }
}

/// SYNC1 (the drives' input latch) after each SYNC0 (their outputs), ns: the latch comes
/// `input_latch_lead_us` before the next sampling instant, SYNC0 `output_shift_us` after one.
pub fn sync1_after_sync0_ns(e: &EthercatConfig, period_ns: u64) -> u64 {
    Timing::Sync0Sync1
        .latch_after_sync0_ns(e, period_ns)
        .unwrap_or_default()
}

/// The last latch instant at or before the DC system time `dc_time_ns`, SYNC0 firing at whole
/// multiples of `period_ns` (ethercrab starts it so) and the latch `latch_after_sync0_ns` after
/// each (SYNC1; 0 for SYNC0 itself); none before the first.
pub fn last_sync1_sys_ns(
    dc_time_ns: u64,
    period_ns: u64,
    latch_after_sync0_ns: u64,
) -> Option<u64> {
    let since = dc_time_ns.checked_sub(latch_after_sync0_ns)?;
    Some(dc_time_ns - since % period_ns.max(1))
}

impl Hardware for EthercatHardware {
    type Error = EthercatError;

    fn limits(&self) -> Limits {
        self.limits
    }

    /// Switches the drives on at once and keeps the bus cycling, one frame per period on the
    /// SYNC0 grid of `t_ns`, with the drives in Switched on (powered, no torque: the brakes
    /// hold the robot) until [`ENABLE_LEAD_PERIODS`] before `t_ns`; then enables operation,
    /// so that the torque-free time between the release of the brakes and the first gated
    /// torque is a few periods, not the whole wait for the first sampling instant `t_ns`.
    fn enable(&mut self, t_ns: u64) -> Result<(), EthercatError> {
        self.torque_permille = [0; 3];
        // A drive in Fault (seen in any frame of the enable): reset once when the operator asked
        // for it, else refused at once. Never reset without the request (CiA 402: the cause
        // is cleared by someone who knows it).
        let mut reset = [false; 3];
        let period_ns = self.period.as_nanos() as u64;
        let enable_at_ns = t_ns.saturating_sub(ENABLE_LEAD_PERIODS * period_ns);
        let start = Instant::now();
        // The enable's timeout counts from the enable operation (or from now, if later).
        let wait_ns = enable_at_ns.saturating_sub(delta_rt::clock::monotonic_ns());
        let timeout = self.enable_timeout + Duration::from_nanos(wait_ns);
        loop {
            let now_ns = delta_rt::clock::monotonic_ns();
            let target = if now_ns < enable_at_ns {
                Target::SwitchedOn
            } else {
                Target::Enabled
            };
            for (d, active) in self.drives.iter_mut().zip(self.active) {
                d.set_target(if active { target } else { Target::Disabled });
            }
            self.exchange(FrameKind::Sampling);
            let active = self.active;
            // Enabled, and the bus in OP: an ESC left in SAFE-OP takes no outputs (a drive
            // that ran its state machine there anyway would start a run the first cycle's
            // working counter fails; the wait ends in the named "did not reach OP" instead).
            let in_op =
                (0..3).all(|i| !active[i] || self.al_states[i] == ethercrab::SubDeviceState::Op);
            if target == Target::Enabled
                && in_op
                && (0..3).all(|i| !active[i] || self.states[i] == State::OperationEnabled)
            {
                break;
            }
            for (i, was_reset) in reset.iter_mut().enumerate() {
                if !self.active[i] || !self.states[i].is_fault() || *was_reset {
                    continue;
                }
                if !self.fault_reset_at_start {
                    return Err(EthercatError::DriveInFault {
                        drive: self.ids[i].clone(),
                        error_code: self.error_code_text(i),
                        hint: "clear the fault's cause, then start with `supervisor run \
                               --fault-reset` (a drive in Fault is never reset without it)",
                    });
                }
                tracing::warn!(
                    "EtherCAT: {} is in Fault (error code {}): one fault reset (requested)",
                    self.ids[i],
                    self.error_code_text(i)
                );
                self.drives[i].request_fault_reset();
                *was_reset = true;
            }
            // A stop (SIGTERM: the supervisor gave up on the start) ends the wait too, with
            // the same diagnosis, so the reason reaches the log before the process goes.
            let stopped = delta_ipc::stop::stop_requested();
            if stopped || start.elapsed() > timeout {
                if let Some(err) = self.not_op_error(start.elapsed()) {
                    return Err(err);
                }
                if let Some(i) = (0..3).find(|i| reset[*i] && self.states[*i].is_fault()) {
                    return Err(EthercatError::DriveInFault {
                        drive: self.ids[i].clone(),
                        error_code: self.error_code_text(i),
                        hint: "it stayed in Fault after the requested fault reset: its cause \
                               is still there",
                    });
                }
                let states: Vec<String> = (0..3)
                    .filter(|i| self.active[*i])
                    .map(|i| format!("{}: {:?}", self.ids[i], self.states[i]))
                    .collect();
                return Err(EthercatError::EnableTimeout {
                    timeout_ms: start.elapsed().as_millis() as u64,
                    states: states.join(", "),
                });
            }
            self.step_drives();
            // The next frame on the SYNC0 grid of `t_ns` (a period from now once past it).
            let now_ns = delta_rt::clock::monotonic_ns();
            let next_ns = if now_ns < t_ns {
                t_ns - (t_ns - now_ns) / period_ns * period_ns
            } else {
                now_ns + period_ns
            };
            std::thread::sleep(Duration::from_nanos(next_ns.saturating_sub(now_ns)));
        }
        self.step_drives();
        // The readings are dated from the first one on (`read`).
        self.latch_anchor = None;
        // Faults of the enable phase (WKC while the bus came up, frames lost meanwhile) do not
        // count.
        self.fault_code = 0;
        self.loss = FrameLoss::new(self.loss_limit);
        self.enabled = true;
        Ok(())
    }

    /// `None` when the sampling frame was lost (a missed cycle, [`super::link`]); with a fault
    /// latched the last reading instead, so that the flag reaches the gate at once.
    fn read(&mut self, t_sample_ns: u64) -> Result<Option<Reading>, EthercatError> {
        self.loss.begin_period();
        // In effect at the sampling instant: what the drives had before this frame.
        let in_effect = self.delivered_permille;
        let back = self.exchange(FrameKind::Sampling);
        if !back {
            // Keep each drive's controlword per its state machine, as after any frame.
            self.step_drives();
            if self.fault_code == 0 {
                return Ok(None);
            }
            self.reading.t_valid_ns = t_sample_ns;
            return Ok(Some(self.reading));
        }
        // The time of the inputs: the latch (SYNC1) pulses since the last reading's, counted
        // on the loop's clock from it (immune to the drift between the two clocks). A frame that
        // came back after later latches carries later inputs; a lost frame keeps the last ones.
        let period_ns = self.period.as_nanos() as u64;
        let latch = self.frame_latch_sys_ns.map(|(latch, _)| latch);
        let now_ns = delta_rt::clock::monotonic_ns();
        let dated = date_reading(self.latch_anchor, latch, t_sample_ns, period_ns, now_ns);
        let t_valid_ns = dated.t_valid_ns;
        if let Some((latch, passed)) = self.frame_latch_sys_ns {
            self.max_latch_to_sample_ns = self.max_latch_to_sample_ns.max(passed - latch);
        }
        self.latch_anchor = dated.anchor;
        self.dates_held += u64::from(dated.held);
        if t_valid_ns > t_sample_ns + period_ns / 2 {
            self.late_latches += 1;
        }
        self.reading.t_valid_ns = t_valid_ns;
        // In effect: the torque the drives had at the sampling instant (the last frame that
        // came back before this one carried it: a torque frame lost leaves the earlier one in
        // effect), as the drive applies it (rounded, clamped), zero for a drive not enabled.
        // Torque actual (0x6077) lags the command by the drive's pipeline and is kept apart
        // (`torque_actual_nm`).
        for (i, axis) in self.axes.iter().enumerate() {
            self.reading.tau_applied_nm[i] = if self.states[i] == State::OperationEnabled {
                axis.scale.permille_to_nm(in_effect[i])
            } else {
                0.0
            };
        }
        // Keep each drive's controlword per its state machine (no automatic fault reset).
        self.step_drives();
        Ok(Some(self.reading))
    }

    fn write(&mut self, tau_nm: &Vector3<f64>, _t_ns: u64) -> Result<(), EthercatError> {
        let mut saturated = false;
        for (i, axis) in self.axes.iter().enumerate() {
            // A drive not taking part (the one-axis check) gets none.
            let p = if self.active[i] {
                axis.scale.nm_to_permille(tau_nm[i])
            } else {
                0
            };
            saturated |= i32::from(p).unsigned_abs() >= u32::from(axis.scale.max_torque_permille);
            self.torque_permille[i] = p;
        }
        self.saturated = saturated;
        // The controlwords stay those `read` chose this period (one state machine step per
        // frame); only the torques change.
        let md = self.md();
        for (i, axis) in self.axes.iter().enumerate() {
            if let Ok(sd) = self.bus.subdevice(md, axis.index) {
                let mut out = sd.outputs_raw_mut();
                self.layouts[i].encode_torque(&mut out, self.torque_permille[i]);
            }
        }
        // Sent now, in a frame of its own: the drives apply it at their SYNC0,
        // `output_shift_us` after the sample it answers (in the next sampling frame it would
        // wait for the SYNC0 after that one: two periods). Checked like every frame; lost,
        // it goes out with the next frame.
        self.exchange(FrameKind::Torque);
        Ok(())
    }

    fn torque_off(&mut self, _t_ns: u64) -> Result<(), EthercatError> {
        self.torque_permille = [0; 3];
        for d in &mut self.drives {
            d.set_target(Target::QuickStop);
        }
        self.step_drives();
        // Sent now, not with the next sample.
        self.exchange(FrameKind::Torque);
        Ok(())
    }

    fn end_period(&mut self, _t_end_ns: u64) -> Result<(), EthercatError> {
        Ok(())
    }

    fn status(&self) -> Status {
        Status {
            fault_code: self.fault_code,
            saturated: self.saturated,
        }
    }

    fn disable(&mut self) {
        if self.disabled {
            return;
        }
        self.disabled = true;
        self.shutdown_drives();
        // Off the loop: what a fault was, drive by drive, with the drives' error codes.
        for line in self.describe_fault() {
            tracing::error!("EtherCAT fault {:#x}: {line}", self.fault_code);
        }
        let states: Vec<String> = (0..3)
            .map(|i| format!("position {}: {:?}", self.ids[i].position, self.states[i]))
            .collect();
        self.leave_op();
        tracing::info!(
            "EtherCAT: drives quick-stopped then voltage disabled ({}), bus sent to PRE-OP; {}; \
             {}; largest time from an input latch to its sampling frame {} us; readings from a \
             later latch than asked {}; dates held to the frame's return {}; {}",
            states.join(", "),
            self.timing_text,
            self.loss_text(),
            self.max_latch_to_sample_ns / 1000,
            self.late_latches,
            self.dates_held,
            txrx::COUNTERS.summary(),
        );
    }
}

impl Drop for EthercatHardware {
    fn drop(&mut self) {
        // Every exit path, a panic's unwinding included: quick stop, then disable voltage.
        self.disable();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;
    /// A SYNC0 instant in DC system time, far from the loop's clock (another epoch, drift).
    const SYS: u64 = 777_000_000_000;
    /// A frame back 100 us after its sampling instant.
    const BACK: u64 = 100_000;

    fn date(anchor: Option<(u64, u64)>, latch: Option<u64>, t: u64) -> (u64, Option<(u64, u64)>) {
        let d = date_reading(anchor, latch, t, P, t + BACK);
        assert!(!d.held);
        (d.t_valid_ns, d.anchor)
    }

    #[test]
    fn when_a_frame_passes_expect_the_last_sync1_before_it() {
        // SYNC0 on whole periods, SYNC1 550 us after each.
        let s1 = 550_000;
        assert_eq!(last_sync1_sys_ns(SYS + 600_000, P, s1), Some(SYS + s1));
        assert_eq!(
            last_sync1_sys_ns(SYS + s1, P, s1),
            Some(SYS + s1),
            "at the pulse"
        );
        assert_eq!(last_sync1_sys_ns(SYS + 500_000, P, s1), Some(SYS - P + s1));
        assert_eq!(last_sync1_sys_ns(100, P, s1), None, "before the first");
        // SYNC0 alone latches at SYNC0.
        assert_eq!(last_sync1_sys_ns(SYS + 600_000, P, 0), Some(SYS));
        let mut e = EthercatConfig::default();
        (e.output_shift_us, e.input_latch_lead_us) = (400, 50);
        assert_eq!(sync1_after_sync0_ns(&e, P), s1);
    }

    #[test]
    fn when_readings_follow_sync0_expect_each_dated_at_its_sampling_instant() {
        let (t, anchor) = date(None, Some(SYS), 10 * P);
        assert_eq!(
            (t, anchor),
            (10 * P, Some((SYS, 10 * P))),
            "the first: as asked"
        );
        let (t, anchor) = date(anchor, Some(SYS + P), 11 * P);
        assert_eq!(t, 11 * P);
        // A latch a few us off the grid (the reference clock's own rounding) still counts one.
        let (t, _) = date(anchor, Some(SYS + 2 * P + 3_000), 12 * P);
        assert_eq!(t, 12 * P);
    }

    #[test]
    fn when_a_frame_comes_back_after_nine_more_sync0s_expect_it_dated_nine_periods_later() {
        let (_, anchor) = date(None, Some(SYS), 10 * P);
        // Asked at 11 ms; the frame passed the drives after the SYNC0 of 20 ms, back at 20.1.
        let d = date_reading(anchor, Some(SYS + 10 * P), 11 * P, P, 20 * P + BACK);
        assert_eq!((d.t_valid_ns, d.held), (20 * P, false));
        // The loop goes on from there: the next reading, asked at 21 ms, is 21 ms.
        let (t, _) = date(d.anchor, Some(SYS + 11 * P), 21 * P);
        assert_eq!(t, 21 * P);
    }

    #[test]
    fn when_no_sync0_passed_or_the_frame_was_lost_expect_the_time_asked_and_no_jump_later() {
        let (_, anchor) = date(None, Some(SYS), 10 * P);
        // The same inputs again (no pulse between the two frames): the time asked.
        let (t, anchor) = date(anchor, Some(SYS), 11 * P);
        assert_eq!((t, anchor), (11 * P, Some((SYS, 11 * P))));
        // A lost frame: the time asked, the anchor kept.
        let (t, kept) = date(anchor, None, 12 * P);
        assert_eq!((t, kept), (12 * P, anchor));
        // The next frame counts its pulses from the last one seen: two, so 13 ms.
        let (t, _) = date(kept, Some(SYS + 2 * P), 13 * P);
        assert_eq!(t, 13 * P);
    }

    #[test]
    fn when_the_dc_clock_runs_away_expect_the_date_held_to_the_frames_return() {
        let (_, anchor) = date(None, Some(SYS), 10 * P);
        // The drives' clock jumped 1 s ahead (or runs fast): 1000 latches counted in one
        // period. The frame came back 100 us after it was sent: the date stays in its period.
        let d = date_reading(anchor, Some(SYS + 1000 * P), 11 * P, P, 11 * P + BACK);
        assert_eq!((d.t_valid_ns, d.held), (11 * P, true));
        // Anchored there: the clock's next latch counts one period from it, not 1000.
        let (t, _) = date(d.anchor, Some(SYS + 1001 * P), 12 * P);
        assert_eq!(t, 12 * P);
        // Running 10 % fast over 100 periods (each reading back in its own period): every date
        // within its period.
        let mut anchor = None;
        for k in 0..100u64 {
            let latch = SYS + (k * P * 11) / 10;
            let t = 10 * P + k * P;
            let d = date_reading(anchor, Some(latch), t, P, t + BACK);
            assert_eq!(d.t_valid_ns, t, "reading {k}");
            anchor = d.anchor;
        }
    }

    #[test]
    fn when_encoding_the_process_data_expect_the_mapping_order_little_endian() {
        assert_eq!(
            outputs_bytes(0x000F, -300, MODE_CST),
            [0x0F, 0, 0xD4, 0xFE, 10]
        );
        // The mapped sizes are the entries' bits.
        let bits = |e: &[u32]| e.iter().map(|v| (v & 0xFF) as usize).sum::<usize>() / 8;
        assert_eq!(bits(&RXPDO_ENTRIES), RXPDO_LEN);
        assert_eq!(bits(&TXPDO_ENTRIES), TXPDO_LEN);
        assert_eq!(expected_wkc([(12, 5); 3]), 9);
        assert_eq!(expected_wkc([(12, 5), (4, 0), (0, 2)]), 3 + 1 + 2);
    }
}
