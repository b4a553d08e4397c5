//! [`EthercatHardware`]: three CiA 402 drives in cyclic synchronous torque mode (CST, mode
//! 10) through `ethercrab`, as [`Hardware`].
//!
//! Start-up ([`EthercatHardware::open`], before the loop): the frame pump ([`super::txrx`])
//! on its own thread (pinned to `realtime.plant_core`, SCHED_FIFO
//! `hardware.ethercat.txrx_priority`); discovery (`init_single_group`: the bus to PRE-OP); for each
//! axis the device type 0x1000 (profile 402), the PDO mapping by SDO (RxPDO 0x1600:
//! controlword 0x6040, target torque 0x6071, modes of operation 0x6060; TxPDO 0x1A00:
//! statusword 0x6041, position actual 0x6064, velocity actual 0x606C, torque actual 0x6077;
//! assigned by 0x1C12 / 0x1C13), mode 10 (0x6060), rated torque 0x6076 and max torque 0x6072;
//! DC SYNC0 and SYNC1 at the control period, after the DC clocks are put on the host's clock
//! ([`align_dc_to_host`]): SYNC0, when the drives take the target torque, fires
//! `hardware.ethercat.output_shift_us` (400) after each of the loop's sampling instants, and
//! SYNC1, when they latch their inputs, `input_latch_lead_us` (50) before each; PRE-OP ->
//! SAFE-OP -> OP requested. [`Hardware::enable`] switches the drives on (Switched on: no
//! torque, the brakes hold) and keeps the bus cycling one frame per period until
//! [`ENABLE_LEAD_PERIODS`] before the first sampling instant, then enables operation with
//! zero torque.
//!
//! The cycle, two frames per period (LRW of the process data, the DC reference time, the AL
//! states):
//! - [`Hardware::read`] at `t_k` ([`delta_core::config::ethercat_aligned_t0`]): the inputs
//!   the drives latched at the SYNC1 just before. The reading is dated by counting SYNC1
//!   pulses ([`Reading::t_valid_ns`]): a frame that came back after later latches carries
//!   later inputs, and the loop publishes them as the sample of their own period.
//! - [`Hardware::write`], when the gated torque arrives: the target torque (per mille of
//!   rated, [`units`]) in a frame of its own, which the drives apply at the SYNC0
//!   `output_shift_us` after the sample (a torque later than that acts a period later).
//!   Sample to torque: 450 us, where one frame per period gave two periods (the torque waits
//!   for the next sampling frame, then for the SYNC0 after it).
//!
//! Every frame is checked: a wrong working
//! counter, a lost frame, a drive's fault bit, a drive that leaves Operation enabled, or the
//! bus leaving OP sets a bit of [`Status::fault_code`] (latched; [`fault`]), which the loop
//! turns into `SENSOR_FLAG_HARDWARE_FAULT`. [`Hardware::torque_off`] (the plant's watchdog):
//! zero torque and a quick stop. [`Hardware::disable`] (every exit path, and `Drop`): quick
//! stop, then disable voltage ([`cia402::Shutdown`]), one frame per period.

use std::time::{Duration, Instant};

use delta_core::Vector3;
use delta_core::config::{ETHERCRAB_EPOCH_OFFSET_NS, EthercatConfig, StackConfig};
use ethercrab::subdevice_group::{DcConfiguration, HasDc, Op};
use ethercrab::{
    DcSync, MainDevice, MainDeviceConfig, PduStorage, RegisterAddress, RetryBehaviour,
    SubDeviceGroup, Timeouts,
};
use futures_lite::future::block_on;
use thiserror::Error;

use super::cia402::{self, Controlword, Drive, Shutdown, ShutdownPhase, State, Target};
use super::txrx;
use super::units::AxisScale;
use crate::hardware::{Hardware, Limits, Reading, Status};

/// Most drives on the bus the group holds.
pub const MAX_SUBDEVICES: usize = 8;
/// Process data image size, bytes (3 drives of 5 + 12 bytes, with room).
pub const PDI_LEN: usize = 128;
const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

/// ethercrab's frame storage: one per process ([`PduStorage::try_split`] succeeds once).
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// Bytes of the outputs (RxPDO 0x1600): controlword u16, target torque i16, mode i8.
pub const RXPDO_LEN: usize = 5;
/// Bytes of the inputs (TxPDO 0x1A00): statusword u16, position i32, velocity i32, torque i16.
pub const TXPDO_LEN: usize = 12;
/// Periods before the first sampling instant at which [`Hardware::enable`] enables operation
/// (the drives are then in Operation enabled, with zero torque, by the first sample).
pub const ENABLE_LEAD_PERIODS: u64 = 2;
/// Cyclic synchronous torque mode (0x6060).
pub const MODE_CST: i8 = 10;
/// Device type 0x1000, low word: the CiA 402 profile.
pub const PROFILE_402: u32 = 402;

/// The RxPDO 0x1600 entries (index << 16 | sub << 8 | bits).
pub const RXPDO_ENTRIES: [u32; 3] = [0x6040_0010, 0x6071_0010, 0x6060_0008];
/// The TxPDO 0x1A00 entries.
pub const TXPDO_ENTRIES: [u32; 4] = [0x6041_0010, 0x6064_0020, 0x606C_0020, 0x6077_0010];

/// The bits of [`Status::fault_code`] (latched: once set, set for the rest of the run).
pub mod fault {
    /// Bits 0-2: the axis's drive reports a fault (statusword bit 3).
    pub const DRIVE_FAULT_AXIS0: u32 = 1 << 0;
    /// Bits 4-6: the axis's drive left Operation enabled after the enable.
    pub const LEFT_OPERATION_AXIS0: u32 = 1 << 4;
    /// The working counter of the process data was not the expected one.
    pub const WORKING_COUNTER: u32 = 1 << 8;
    /// A frame did not come back within `hardware.ethercat.frame_timeout_us` (or tx/rx failed).
    pub const FRAME_LOST: u32 = 1 << 9;
    /// A drive's EtherCAT state left OP.
    pub const LEFT_OP: u32 = 1 << 10;
}

/// Why the EtherCAT hardware cannot start or go on.
#[derive(Debug, Error)]
pub enum EthercatError {
    /// The interface does not exist.
    #[error("EtherCAT: no network interface {0:?} (ip link)")]
    NoInterface(String),
    /// The raw socket cannot be opened (no CAP_NET_RAW: run as root).
    #[error(
        "EtherCAT: cannot open a raw socket on {interface:?}: {source} (needs root or CAP_NET_RAW)"
    )]
    Socket {
        /// The interface.
        interface: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// ethercrab failed at a step.
    #[error("EtherCAT: {step}: {source} ({})", txrx::COUNTERS.summary())]
    Bus {
        /// What was being done.
        step: &'static str,
        /// ethercrab's error.
        source: ethercrab::error::Error,
    },
    /// An SDO of a drive failed.
    #[error("EtherCAT: drive at position {position}: SDO {index:#06x}:{sub}: {source}")]
    Sdo {
        /// The drive.
        position: u16,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// ethercrab's error.
        source: ethercrab::error::Error,
    },
    /// The configured drive is not on the bus.
    #[error("EtherCAT: no drive at position {position} (found {found} on the bus)")]
    MissingDrive {
        /// Configured position.
        position: u16,
        /// Devices found.
        found: usize,
    },
    /// The device is not a CiA 402 drive.
    #[error(
        "EtherCAT: device at position {position} ({name}) has device type {device_type:#010x}, not profile 402"
    )]
    NotADrive {
        /// Position.
        position: u16,
        /// Its name.
        name: String,
        /// 0x1000.
        device_type: u32,
    },
    /// The drive refused an SDO of the PDO mapping (a drive with a fixed mapping, or another
    /// layout): the driver needs its own mapping.
    #[error(
        "EtherCAT: drive at position {position} refused the PDO mapping (SDO {index:#06x}:{sub} \
         write: {source}); the driver needs a configurable mapping: RxPDO 0x1600 = controlword \
         0x6040, target torque 0x6071, mode 0x6060; TxPDO 0x1A00 = statusword 0x6041, \
         position 0x6064, velocity 0x606C, torque 0x6077"
    )]
    PdoMapping {
        /// The drive.
        position: u16,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// ethercrab's error.
        source: ethercrab::error::Error,
    },
    /// The drive's process data are not the mapped sizes.
    #[error(
        "EtherCAT: drive at position {position} maps {inputs} input and {outputs} output bytes, expected {TXPDO_LEN} and {RXPDO_LEN}"
    )]
    Mapping {
        /// Position.
        position: u16,
        /// Input bytes.
        inputs: usize,
        /// Output bytes.
        outputs: usize,
    },
    /// A drive did not reach the EtherCAT state OP (its ESC refused it) in time.
    #[error(
        "EtherCAT: drive at position {position} did not reach OP within {timeout_ms} ms: it \
         is in {state} (AL status code {al_status}); no torque was sent"
    )]
    NotOp {
        /// The drive.
        position: u16,
        /// How long it was waited for (`hardware.ethercat.enable_timeout_ms`, or less when
        /// the start was stopped).
        timeout_ms: u64,
        /// Its EtherCAT state.
        state: String,
        /// Its AL status code (why, by the ESC).
        al_status: String,
    },
    /// The drives did not reach Operation enabled in time.
    #[error("EtherCAT: drives not in Operation enabled within {timeout_ms} ms (states {states:?})")]
    EnableTimeout {
        /// The limit.
        timeout_ms: u64,
        /// The last states of the three drives.
        states: [State; 3],
    },
    /// A drive is in Fault at start: refused without a fault reset request, or the requested
    /// reset did not clear it.
    #[error("EtherCAT: drive at position {position} is in Fault: {hint}")]
    DriveInFault {
        /// The drive.
        position: u16,
        /// What to do.
        hint: &'static str,
    },
    /// `PduStorage` was split already (one EtherCAT master per process).
    #[error("EtherCAT: the master can be opened once per process")]
    AlreadyOpen,
}

impl EthercatError {
    fn bus(step: &'static str) -> impl FnOnce(ethercrab::error::Error) -> Self {
        move |source| Self::Bus { step, source }
    }
}

type Group = SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, ethercrab::DefaultLock, Op, HasDc>;

/// One joint's drive: where it is in the group and its scale.
#[derive(Debug, Clone, Copy)]
struct Axis {
    index: usize,
    scale: AxisScale,
}

/// The inputs of one drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveInputs {
    /// 0x6041.
    pub statusword: u16,
    /// 0x6064, counts.
    pub position: i32,
    /// 0x606C, counts/s.
    pub velocity: i32,
    /// 0x6077, per mille of rated.
    pub torque: i16,
}

impl DriveInputs {
    /// Decodes the TxPDO bytes (little endian, in mapping order).
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        if b.len() < TXPDO_LEN {
            return None;
        }
        Some(Self {
            statusword: u16::from_le_bytes([b[0], b[1]]),
            position: i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
            velocity: i32::from_le_bytes([b[6], b[7], b[8], b[9]]),
            torque: i16::from_le_bytes([b[10], b[11]]),
        })
    }
}

/// Encodes the RxPDO bytes (little endian, in mapping order).
pub fn outputs_bytes(controlword: u16, torque_permille: i16, mode: i8) -> [u8; RXPDO_LEN] {
    let c = controlword.to_le_bytes();
    let t = torque_permille.to_le_bytes();
    [c[0], c[1], t[0], t[1], mode as u8]
}

/// The expected working counter of the process data of drives with inputs and outputs (LRW:
/// +1 per read, +2 per write).
pub fn expected_wkc(drives_with_io: usize) -> u16 {
    (3 * drives_with_io) as u16
}

/// Three CiA 402 drives on EtherCAT (module docs).
pub struct EthercatHardware {
    maindevice: &'static MainDevice<'static>,
    group: Group,
    axes: [Axis; 3],
    drives: [Drive; 3],
    states: [State; 3],
    /// Each drive's EtherCAT state, as of the last frame.
    al_states: [ethercrab::SubDeviceState; 3],
    torque_permille: [i16; 3],
    reading: Reading,
    /// The drives' torque actual (0x6077) of the last frame, joint N m.
    torque_actual_nm: Vector3<f64>,
    fault_code: u32,
    expected_wkc: u16,
    enabled: bool,
    disabled: bool,
    saturated: bool,
    period: Duration,
    /// A cyclic frame not back within this is sent again (`hardware.ethercat.frame_timeout_us`).
    frame_timeout: Duration,
    /// Resends of a cyclic frame before it is lost (`hardware.ethercat.frame_retries`).
    frame_retries: u8,
    enable_timeout: Duration,
    /// `hardware.ethercat.fault_reset_at_start`: the operator asked for one fault reset of the
    /// drives found in Fault at this start.
    fault_reset_at_start: bool,
    shutdown_cycles: u32,
    limits: Limits,
    /// Largest time from the input latch (SYNC1) to the sampling frame that read it, ns: the
    /// loop's phase against the drives' (`input_latch_lead_us` plus the frame's own time, and
    /// the stalls).
    pub max_latch_to_sample_ns: u64,
    /// The SYNC1 instant (DC system time) whose inputs the last frame carried, and the DC
    /// time at which that frame passed the reference clock, ns; none if it was lost.
    frame_latch_sys_ns: Option<(u64, u64)>,
    /// SYNC1 (the input latch) comes this long after each SYNC0 (the outputs), ns.
    sync1_after_sync0_ns: u64,
    /// The last reading's SYNC1 instant (DC system time) and its time on the loop's clock,
    /// ns: the pulses counted from it date the next reading ([`Hardware::read`]).
    latch_anchor: Option<(u64, u64)>,
    /// Readings that came from a later latch than the one asked for (a frame back late).
    pub late_latches: u64,
}

impl core::fmt::Debug for EthercatHardware {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EthercatHardware")
            .field("states", &self.states)
            .field("fault_code", &self.fault_code)
            .finish_non_exhaustive()
    }
}

/// Checks that `interface` exists (before anything else).
pub fn check_interface(interface: &str) -> Result<(), EthercatError> {
    delta_core::config::check_interface_name(interface)
        .map_err(|_| EthercatError::NoInterface(interface.into()))?;
    if std::path::Path::new("/sys/class/net")
        .join(interface)
        .exists()
    {
        Ok(())
    } else {
        Err(EthercatError::NoInterface(interface.into()))
    }
}

/// Checks that a raw socket can be opened on `interface` (root or CAP_NET_RAW).
pub fn check_raw_socket(interface: &str) -> Result<(), EthercatError> {
    // SAFETY: plain socket(2); the descriptor is closed below.
    let fd = unsafe {
        libc::socket(
            libc::AF_PACKET,
            libc::SOCK_RAW,
            i32::from((0x88A4u16).to_be()),
        )
    };
    if fd < 0 {
        return Err(EthercatError::Socket {
            interface: interface.into(),
            source: std::io::Error::last_os_error(),
        });
    }
    // SAFETY: fd is ours.
    unsafe { libc::close(fd) };
    Ok(())
}

fn spawn_txrx(
    cfg: &StackConfig,
    e: &EthercatConfig,
    tx: ethercrab::PduTx<'static>,
    rx: ethercrab::PduRx<'static>,
) -> Result<(), EthercatError> {
    let socket_err = |source| EthercatError::Socket {
        interface: e.interface.clone(),
        source,
    };
    let pump = txrx::Pump::open(&e.interface).map_err(socket_err)?;
    let core = cfg.realtime.plant_core;
    let prio = e.txrx_priority;
    std::thread::Builder::new()
        .name("ethercat-txrx".into())
        .spawn(move || {
            // Pinned to the plant's core, above the plant's loop: the loop's frame wakes it on
            // the same core (no cross-core wake-up, docs/ARCHITECTURE.md).
            let _ = delta_rt::rt::setup_realtime(&delta_rt::rt::RtRequest {
                core,
                fifo_priority: Some(prio),
                lock_memory: false,
                hold_dma_latency: false,
                require: false,
            });
            // Its allocations count in the plant loop's figure (`loop_allocations`): the
            // pump is on the cycle's path.
            delta_rt::alloc_count::arm_helper_thread();
            pump.run(tx, rx);
        })
        .map_err(socket_err)?;
    Ok(())
}

impl EthercatHardware {
    /// Discovers and configures the drives of `cfg.hardware.ethercat`, up to SAFE-OP with DC
    /// SYNC0 every `run.period_ns` (module docs). Allocates; before the loop.
    pub fn open(cfg: &StackConfig) -> Result<Self, EthercatError> {
        let e = &cfg.hardware.ethercat;
        check_interface(&e.interface)?;
        let (tx, rx, pdu_loop) = PDU_STORAGE
            .try_split()
            .map_err(|_| EthercatError::AlreadyOpen)?;
        spawn_txrx(cfg, e, tx, rx)?;
        // ethercrab's own timeout is the start-up one; the cycle's frames have a deadline of
        // their own (`exchange`).
        let startup_frame_timeout = Duration::from_millis(e.startup_frame_timeout_ms);
        // One master per process (the storage splits once): it lives as long as the process.
        let md: &'static MainDevice<'static> = Box::leak(Box::new(MainDevice::new(
            pdu_loop,
            Timeouts {
                pdu: startup_frame_timeout,
                // The EEPROM's busy-wait (frames polling its status) within the same bound:
                // ethercrab's 10 ms default failed a start on a 30 ms stall of one reply.
                eeprom: startup_frame_timeout,
                state_transition: Duration::from_secs(5),
                mailbox_response: Duration::from_millis(1000),
                ..Timeouts::default()
            },
            MainDeviceConfig {
                // At start-up a frame lost on the wire is sent again this many times before
                // the start fails (in the cycle `exchange` resends on its own deadline).
                retry_behaviour: RetryBehaviour::Count(usize::from(e.frame_retries)),
                ..MainDeviceConfig::default()
            },
        )));
        let period = Duration::from_nanos(cfg.run.period_ns);
        let sync1_after_sync0_ns = sync1_after_sync0_ns(e, cfg.run.period_ns);
        let mut group =
            block_on(md.init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercrab::std::ethercat_now))
                .map_err(EthercatError::bus("discovery (INIT -> PRE-OP)"))?;
        let found = group.len();
        let mut axes = [Axis {
            index: 0,
            scale: AxisScale::of(&e.axes[0]),
        }; 3];
        for (i, a) in e.axes.iter().enumerate() {
            let index = usize::from(a.slave_position);
            if index >= found {
                return Err(EthercatError::MissingDrive {
                    position: a.slave_position,
                    found,
                });
            }
            axes[i] = Axis {
                index,
                scale: AxisScale::of(a),
            };
        }
        for mut sd in group.iter_mut(md) {
            sd.set_dc_sync(DcSync::Disabled);
        }
        for (i, a) in e.axes.iter().enumerate() {
            let mut sd = group
                .iter_mut(md)
                .nth(axes[i].index)
                .expect("index checked above");
            let position = a.slave_position;
            let sdo_err = |index, sub| {
                move |source| EthercatError::Sdo {
                    position,
                    index,
                    sub,
                    source,
                }
            };
            let device_type: u32 = block_on(sd.sdo_read(0x1000, 0)).map_err(sdo_err(0x1000, 0))?;
            if device_type & 0xFFFF != PROFILE_402 {
                return Err(EthercatError::NotADrive {
                    position,
                    name: sd.name().to_string(),
                    device_type,
                });
            }
            let mapping = block_on(async {
                let w8 = |idx: u16, sub: u8, v: u8| sd.sdo_write(idx, sub, v);
                w8(0x1C12, 0, 0).await.map_err(sdo_err(0x1C12, 0))?;
                w8(0x1C13, 0, 0).await.map_err(sdo_err(0x1C13, 0))?;
                w8(0x1600, 0, 0).await.map_err(sdo_err(0x1600, 0))?;
                for (k, entry) in RXPDO_ENTRIES.iter().enumerate() {
                    let sub = k as u8 + 1;
                    sd.sdo_write(0x1600, sub, *entry)
                        .await
                        .map_err(sdo_err(0x1600, sub))?;
                }
                w8(0x1600, 0, RXPDO_ENTRIES.len() as u8)
                    .await
                    .map_err(sdo_err(0x1600, 0))?;
                w8(0x1A00, 0, 0).await.map_err(sdo_err(0x1A00, 0))?;
                for (k, entry) in TXPDO_ENTRIES.iter().enumerate() {
                    let sub = k as u8 + 1;
                    sd.sdo_write(0x1A00, sub, *entry)
                        .await
                        .map_err(sdo_err(0x1A00, sub))?;
                }
                w8(0x1A00, 0, TXPDO_ENTRIES.len() as u8)
                    .await
                    .map_err(sdo_err(0x1A00, 0))?;
                sd.sdo_write(0x1C12, 1, 0x1600u16)
                    .await
                    .map_err(sdo_err(0x1C12, 1))?;
                w8(0x1C12, 0, 1).await.map_err(sdo_err(0x1C12, 0))?;
                sd.sdo_write(0x1C13, 1, 0x1A00u16)
                    .await
                    .map_err(sdo_err(0x1C13, 1))?;
                w8(0x1C13, 0, 1).await.map_err(sdo_err(0x1C13, 0))?;
                Ok::<(), EthercatError>(())
            });
            // A refused mapping object says what is wrong: the drive's layout is not ours.
            mapping.map_err(|err| match err {
                EthercatError::Sdo {
                    position,
                    index,
                    sub,
                    source,
                } => EthercatError::PdoMapping {
                    position,
                    index,
                    sub,
                    source,
                },
                other => other,
            })?;
            block_on(async {
                sd.sdo_write(0x6060, 0, MODE_CST)
                    .await
                    .map_err(sdo_err(0x6060, 0))?;
                sd.sdo_write(0x6076, 0, a.rated_torque_mnm)
                    .await
                    .map_err(sdo_err(0x6076, 0))?;
                sd.sdo_write(0x6072, 0, a.max_torque_permille)
                    .await
                    .map_err(sdo_err(0x6072, 0))?;
                Ok::<(), EthercatError>(())
            })?;
            // SYNC0: the drives apply the target; SYNC1, this long after it: they latch
            // their inputs (just before the next sampling instant).
            sd.set_dc_sync(DcSync::Sync01 {
                sync1_period: Duration::from_nanos(sync1_after_sync0_ns),
            });
        }
        let group = block_on(group.into_pre_op_pdi(md))
            .map_err(EthercatError::bus("process data mapping (PRE-OP with PDI)"))?;
        let mut with_io = 0;
        for (i, a) in e.axes.iter().enumerate() {
            let sd = group
                .subdevice(md, axes[i].index)
                .map_err(EthercatError::bus("drive lookup"))?;
            let (inputs, outputs) = (sd.inputs_raw().len(), sd.outputs_raw().len());
            if inputs != TXPDO_LEN || outputs != RXPDO_LEN {
                return Err(EthercatError::Mapping {
                    position: a.slave_position,
                    inputs,
                    outputs,
                });
            }
            with_io += 1;
        }
        // SYNC0 is started on the system time's grid: put that on the loop's grid first.
        let dc_drives: Vec<_> = group.iter(md).filter(|sd| sd.dc_support().any()).collect();
        // SYNC0 (the outputs) output_shift_us after each sampling instant.
        let dc_alignment = align_dc_to_host(&dc_drives, -((e.output_shift_us * 1000) as i64))?;
        drop(dc_drives);
        tracing::info!(
            "EtherCAT: DC clock {} us off the host's, put on it (dated by a {} us round trip): \
             SYNC0 (outputs) {} us after each sampling instant, SYNC1 (inputs) {} us before",
            dc_alignment.error_ns / 1000,
            dc_alignment.round_trip_ns / 1000,
            e.output_shift_us,
            e.input_latch_lead_us,
        );
        let group = block_on(group.configure_dc_sync(
            md,
            DcConfiguration {
                start_delay: Duration::from_millis(100),
                sync0_period: period,
                sync0_shift: Duration::ZERO,
            },
        ))
        .map_err(EthercatError::bus("DC SYNC0 configuration"))?;
        let group =
            block_on(group.into_safe_op(md)).map_err(EthercatError::bus("PRE-OP -> SAFE-OP"))?;
        let group = block_on(group.request_into_op(md))
            .map_err(EthercatError::bus("SAFE-OP -> OP (request)"))?;
        let tau_max_nm = axes.map(|a| a.scale.max_joint_torque_nm());
        let shutdown_cycles = (e.shutdown_step_ms * 1_000_000 / cfg.run.period_ns).max(1) as u32;
        let mut hw = Self {
            maindevice: md,
            group,
            axes,
            drives: [Drive::new(); 3],
            states: [State::NotReadyToSwitchOn; 3],
            al_states: [ethercrab::SubDeviceState::None; 3],
            torque_permille: [0; 3],
            reading: Reading {
                q_rad: Vector3::zeros(),
                tau_applied_nm: Vector3::zeros(),
                t_valid_ns: 0,
            },
            torque_actual_nm: Vector3::zeros(),
            fault_code: 0,
            expected_wkc: expected_wkc(with_io),
            enabled: false,
            disabled: false,
            saturated: false,
            period,
            frame_timeout: Duration::from_micros(e.frame_timeout_us),
            frame_retries: e.frame_retries,
            enable_timeout: Duration::from_millis(e.enable_timeout_ms),
            fault_reset_at_start: e.fault_reset_at_start,
            shutdown_cycles,
            limits: Limits {
                tau_max_nm,
                q_min_rad: cfg.plant.q_min_rad,
                q_max_rad: cfg.plant.q_max_rad,
            },
            max_latch_to_sample_ns: 0,
            frame_latch_sys_ns: None,
            sync1_after_sync0_ns,
            latch_anchor: None,
            late_latches: 0,
        };
        hw.write_outputs(Controlword::DisableVoltage);
        Ok(hw)
    }

    fn md(&self) -> &'static MainDevice<'static> {
        self.maindevice
    }

    /// The drives' torque actual (0x6077) of the last frame, joint N m.
    pub fn torque_actual_nm(&self) -> Vector3<f64> {
        self.torque_actual_nm
    }

    /// The drives' states as of the last frame.
    pub fn states(&self) -> [State; 3] {
        self.states
    }

    /// Puts the controlword `cmd` (for every drive) and the held torques in the outputs.
    fn write_outputs(&mut self, cmd: Controlword) {
        self.write_outputs_each([cmd; 3]);
    }

    fn write_outputs_each(&mut self, cmds: [Controlword; 3]) {
        let md = self.md();
        for (i, axis) in self.axes.iter().enumerate() {
            if let Ok(sd) = self.group.subdevice(md, axis.index) {
                let bytes = outputs_bytes(cmds[i].bits(), self.torque_permille[i], MODE_CST);
                let mut out = sd.outputs_raw_mut();
                if out.len() >= RXPDO_LEN {
                    out[..RXPDO_LEN].copy_from_slice(&bytes);
                }
            }
        }
    }

    /// One frame: sends the outputs, reads the inputs, checks the working counter and the
    /// states. Never allocates; a lost frame keeps the last reading.
    ///
    /// The frame has `frame_timeout` to come back, and is sent again (a new frame, the same
    /// outputs) up to `frame_retries` times; then it is lost. This deadline is the cycle's own,
    /// not ethercrab's PDU timeout, which is the start-up one (`startup_frame_timeout_ms`): the
    /// frame that missed it is dropped (ethercrab frees its slot; a reply that comes later is
    /// a stray one, counted by the frame pump).
    fn exchange(&mut self) {
        let md = self.md();
        let mut reply = None;
        for _ in 0..=self.frame_retries {
            let frame = async { Some(self.group.tx_rx_dc(md).await) };
            let deadline = async {
                async_io::Timer::after(self.frame_timeout).await;
                None
            };
            // `or` polls the frame first: a reply there at the deadline is taken.
            reply = block_on(futures_lite::future::or(frame, deadline));
            if reply.is_some() {
                break;
            }
        }
        match reply {
            None | Some(Err(_)) => {
                self.fault_code |= fault::FRAME_LOST;
                self.frame_latch_sys_ns = None;
            }
            Some(Ok(resp)) => {
                // The drives latch their inputs at SYNC1: this frame carries those of the
                // last SYNC1 before it passed the reference clock.
                let dc_time_ns = resp.extra.dc_system_time;
                self.frame_latch_sys_ns = last_sync1_sys_ns(
                    dc_time_ns,
                    self.period.as_nanos() as u64,
                    self.sync1_after_sync0_ns,
                )
                .map(|latch| (latch, dc_time_ns));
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
                    let Ok(sd) = self.group.subdevice(md, axis.index) else {
                        continue;
                    };
                    let Some(inp) = DriveInputs::from_bytes(&sd.inputs_raw()) else {
                        continue;
                    };
                    let state = State::from_statusword(inp.statusword);
                    self.states[i] = state;
                    if state.is_fault() {
                        self.fault_code |= fault::DRIVE_FAULT_AXIS0 << i;
                    }
                    if self.enabled && state != State::OperationEnabled {
                        self.fault_code |= fault::LEFT_OPERATION_AXIS0 << i;
                    }
                    q[i] = axis.scale.counts_to_rad(inp.position);
                    self.torque_actual_nm[i] = axis.scale.permille_to_nm(inp.torque);
                }
                self.reading.q_rad = q;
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
        let al_status = match self.group.subdevice(md, axis.index) {
            Ok(sd) => match block_on(sd.status()) {
                Ok((_, code)) => code.to_string(),
                Err(ethercrab::error::Error::SubDevice(code)) => code.to_string(),
                Err(e) => format!("not readable: {e}"),
            },
            Err(e) => format!("not readable: {e}"),
        };
        Some(EthercatError::NotOp {
            // The group holds every drive of the bus, in bus order.
            position: axis.index as u16,
            timeout_ms: waited.as_millis() as u64,
            state: self.al_states[i].to_string(),
            al_status,
        })
    }

    /// Drives the state machines one step from the last states and writes the commands.
    fn step_drives(&mut self) {
        let cmds = [0, 1, 2].map(|i| self.drives[i].step(self.states[i]));
        self.write_outputs_each(cmds);
    }
}

/// The time of a reading asked for at `t_sample_ns` whose frame carried the inputs latched
/// at the latch instant `latch_sys_ns` (SYNC1, DC system time; none: the frame was lost), dated
/// by the latch pulses since the last reading's (`anchor`: its latch and its time on the loop's
/// clock). Returns the reading's time and the anchor for the next one.
///
/// One pulse since the last reading: `t_sample_ns` itself (the loop's sampling instants follow
/// the latches); `n` pulses: `n - 1` periods later, a frame that came back after later ones. No
/// pulse (the same inputs again) or no anchor (the first reading, a lost frame): `t_sample_ns`
/// (a lost frame keeps the anchor). Counting pulses keeps the drift between the DC clock and
/// the host's out of the date.
pub fn date_reading(
    anchor: Option<(u64, u64)>,
    latch_sys_ns: Option<u64>,
    t_sample_ns: u64,
    period_ns: u64,
) -> (u64, Option<(u64, u64)>) {
    let Some(latch) = latch_sys_ns else {
        return (t_sample_ns, anchor);
    };
    let t_valid_ns = match anchor {
        Some((prev_sys, prev_ns)) if latch >= prev_sys => {
            let pulses = (latch - prev_sys + period_ns / 2) / period_ns;
            (prev_ns + pulses * period_ns).max(t_sample_ns)
        }
        _ => t_sample_ns,
    };
    (t_valid_ns, Some((latch, t_valid_ns)))
}

/// SYNC1 (the drives' input latch) after each SYNC0 (their outputs), ns: the latch comes
/// `input_latch_lead_us` before the next sampling instant, SYNC0 `output_shift_us` after one.
pub fn sync1_after_sync0_ns(e: &EthercatConfig, period_ns: u64) -> u64 {
    period_ns.saturating_sub((e.output_shift_us + e.input_latch_lead_us) * 1000)
}

/// The last SYNC1 instant at or before the DC system time `dc_time_ns`, SYNC0 firing at whole
/// multiples of `period_ns` (ethercrab starts it so) and SYNC1 `sync1_after_sync0_ns` after
/// each; none before the first.
pub fn last_sync1_sys_ns(
    dc_time_ns: u64,
    period_ns: u64,
    sync1_after_sync0_ns: u64,
) -> Option<u64> {
    let since = dc_time_ns.checked_sub(sync1_after_sync0_ns)?;
    Some(dc_time_ns - since % period_ns.max(1))
}

/// Reads of the reference clock taken to align it with the host's clock (the one with the
/// shortest round trip dates it).
const DC_ALIGN_READS: usize = 64;

/// What [`align_dc_to_host`] found and did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DcAlignment {
    /// The DC system time minus ethercrab's time (the host's clock, `ethercat_now`) before
    /// the correction, ns: ethercrab's offsets date the clocks from a frame latched earlier
    /// than its "now", so the drives' clocks ran ahead by hundreds of us (335 us measured on
    /// veth): the drives' DC events fired that long before the times set for them.
    pub error_ns: i64,
    /// The round trip of the read that dated the reference clock, ns (the error's bound
    /// is half of it).
    pub round_trip_ns: u64,
}

/// Moves the DC system time of every DC drive so that it leads the host's clock by
/// `lead_ns` (negative: lags; the host's clock is ethercrab's time, `CLOCK_MONOTONIC` less
/// [`delta_core::config::ETHERCRAB_EPOCH_OFFSET_NS`]): then SYNC0, started on the system
/// time's grid, fires `lead_ns` before each of the loop's sampling instants
/// ([`delta_core::config::ethercat_aligned_t0`]; `-output_shift_us` puts it after them), and
/// SYNC1 at its fixed time after SYNC0. Start-up only (PRE-OP, before SYNC0 is configured): the
/// reference clock is read [`DC_ALIGN_READS`] times between two stamps of the host's clock;
/// the read with the shortest round trip dates it at its midpoint. Drift is not corrected.
fn align_dc_to_host<S>(
    drives: &[ethercrab::SubDeviceRef<'_, S>],
    lead_ns: i64,
) -> Result<DcAlignment, EthercatError> {
    let Some(reference) = drives.first() else {
        return Ok(DcAlignment::default());
    };
    let mut best: Option<(u64, i64)> = None;
    for _ in 0..DC_ALIGN_READS {
        let before = delta_rt::clock::monotonic_ns();
        let sys: u64 = block_on(reference.register_read(RegisterAddress::DcSystemTime))
            .map_err(EthercatError::bus("DC alignment (system time read)"))?;
        let after = delta_rt::clock::monotonic_ns();
        let round_trip = after - before;
        let host = (before + round_trip / 2).saturating_sub(ETHERCRAB_EPOCH_OFFSET_NS);
        let error = sys as i64 - host as i64;
        if best.is_none_or(|(rt, _)| round_trip < rt) {
            best = Some((round_trip, error));
        }
    }
    let (round_trip_ns, error_ns) = best.unwrap_or_default();
    let correction = lead_ns - error_ns;
    for sd in drives {
        let offset: u64 = block_on(sd.register_read(RegisterAddress::DcSystemTimeOffset))
            .map_err(EthercatError::bus("DC alignment (offset read)"))?;
        block_on(sd.register_write(
            RegisterAddress::DcSystemTimeOffset,
            offset.wrapping_add_signed(correction),
        ))
        .map_err(EthercatError::bus("DC alignment (offset write)"))?;
    }
    Ok(DcAlignment {
        error_ns,
        round_trip_ns,
    })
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
            for d in &mut self.drives {
                d.set_target(target);
            }
            self.exchange();
            if target == Target::Enabled
                && self.states.iter().all(|s| *s == State::OperationEnabled)
            {
                break;
            }
            for (i, was_reset) in reset.iter_mut().enumerate() {
                if !self.states[i].is_fault() || *was_reset {
                    continue;
                }
                let position = self.axes[i].index as u16;
                if !self.fault_reset_at_start {
                    return Err(EthercatError::DriveInFault {
                        position,
                        hint: "clear the fault's cause, then start with `supervisor run \
                               --fault-reset` (a drive in Fault is never reset without it)",
                    });
                }
                tracing::warn!(
                    "EtherCAT: drive at position {position} is in Fault: one fault reset \
                     (requested)"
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
                        position: self.axes[i].index as u16,
                        hint: "it stayed in Fault after the requested fault reset: its cause \
                               is still there",
                    });
                }
                return Err(EthercatError::EnableTimeout {
                    timeout_ms: start.elapsed().as_millis() as u64,
                    states: self.states,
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
        // Faults of the enable phase (WKC while the bus came up) do not count.
        self.fault_code = 0;
        self.enabled = true;
        Ok(())
    }

    fn read(&mut self, t_sample_ns: u64) -> Result<Reading, EthercatError> {
        self.exchange();
        // The time of the inputs: the latch (SYNC1) pulses since the last reading's, counted
        // on the loop's clock from it (immune to the drift between the two clocks). A frame that
        // came back after later latches carries later inputs; a lost frame keeps the last ones.
        let period_ns = self.period.as_nanos() as u64;
        let latch = self.frame_latch_sys_ns.map(|(latch, _)| latch);
        let (t_valid_ns, anchor) = date_reading(self.latch_anchor, latch, t_sample_ns, period_ns);
        if let Some((latch, passed)) = self.frame_latch_sys_ns {
            self.max_latch_to_sample_ns = self.max_latch_to_sample_ns.max(passed - latch);
        }
        self.latch_anchor = anchor;
        if t_valid_ns > t_sample_ns + period_ns / 2 {
            self.late_latches += 1;
        }
        self.reading.t_valid_ns = t_valid_ns;
        // In effect: the commanded torque as the drive applies it (rounded, clamped), zero
        // for a drive not enabled; computed now, so a lost frame (flagged in the next
        // sample's fault code) never reports a stale torque. Torque actual (0x6077) lags the
        // command by the drive's pipeline and is kept apart (`torque_actual_nm`).
        for (i, axis) in self.axes.iter().enumerate() {
            self.reading.tau_applied_nm[i] = if self.states[i] == State::OperationEnabled {
                axis.scale.permille_to_nm(self.torque_permille[i])
            } else {
                0.0
            };
        }
        // Keep each drive's controlword per its state machine (no automatic fault reset).
        self.step_drives();
        Ok(self.reading)
    }

    fn write(&mut self, tau_nm: &Vector3<f64>, _t_ns: u64) -> Result<(), EthercatError> {
        let mut saturated = false;
        for (i, axis) in self.axes.iter().enumerate() {
            let p = axis.scale.nm_to_permille(tau_nm[i]);
            saturated |= i32::from(p).unsigned_abs() >= u32::from(axis.scale.max_torque_permille);
            self.torque_permille[i] = p;
        }
        self.saturated = saturated;
        // The controlwords stay those `read` chose this period (one state machine step per
        // frame); only the torques change.
        let md = self.md();
        for (i, axis) in self.axes.iter().enumerate() {
            if let Ok(sd) = self.group.subdevice(md, axis.index) {
                let mut out = sd.outputs_raw_mut();
                if out.len() >= RXPDO_LEN {
                    out[2..4].copy_from_slice(&self.torque_permille[i].to_le_bytes());
                }
            }
        }
        // Sent now, in a frame of its own: the drives apply it at their SYNC0,
        // `output_shift_us` after the sample it answers (in the next sampling frame it would
        // wait for the SYNC0 after that one: two periods). Checked like every frame.
        self.exchange();
        Ok(())
    }

    fn torque_off(&mut self, _t_ns: u64) -> Result<(), EthercatError> {
        self.torque_permille = [0; 3];
        for d in &mut self.drives {
            d.set_target(Target::QuickStop);
        }
        self.step_drives();
        // Sent now, not with the next sample.
        self.exchange();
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
        self.enabled = false;
        self.torque_permille = [0; 3];
        let mut seq = Shutdown::new(self.shutdown_cycles);
        while seq.phase() != ShutdownPhase::Done {
            let t = Instant::now();
            self.write_outputs(seq.command());
            self.exchange();
            seq.observe(&self.states);
            std::thread::sleep(self.period.saturating_sub(t.elapsed()));
        }
        self.write_outputs(cia402::Controlword::DisableVoltage);
        self.exchange();
        tracing::info!(
            "EtherCAT: drives quick-stopped then voltage disabled (states {:?}); largest time \
             from an input latch to its sampling frame {} us; readings from a later latch than \
             asked {}; {}",
            self.states,
            self.max_latch_to_sample_ns / 1000,
            self.late_latches,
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
        let mut e = EthercatConfig::default();
        (e.output_shift_us, e.input_latch_lead_us) = (400, 50);
        assert_eq!(sync1_after_sync0_ns(&e, P), s1);
    }

    #[test]
    fn when_readings_follow_sync0_expect_each_dated_at_its_sampling_instant() {
        let (t, anchor) = date_reading(None, Some(SYS), 10 * P, P);
        assert_eq!(
            (t, anchor),
            (10 * P, Some((SYS, 10 * P))),
            "the first: as asked"
        );
        let (t, anchor) = date_reading(anchor, Some(SYS + P), 11 * P, P);
        assert_eq!(t, 11 * P);
        // A latch a few us off the grid (the reference clock's own rounding) still counts one.
        let (t, _) = date_reading(anchor, Some(SYS + 2 * P + 3_000), 12 * P, P);
        assert_eq!(t, 12 * P);
    }

    #[test]
    fn when_a_frame_comes_back_after_nine_more_sync0s_expect_it_dated_nine_periods_later() {
        let (_, anchor) = date_reading(None, Some(SYS), 10 * P, P);
        // Asked at 11 ms; the frame passed the drives after the SYNC0 of 20 ms.
        let (t, anchor) = date_reading(anchor, Some(SYS + 10 * P), 11 * P, P);
        assert_eq!(t, 20 * P);
        // The loop goes on from there: the next reading, asked at 21 ms, is 21 ms.
        let (t, _) = date_reading(anchor, Some(SYS + 11 * P), 21 * P, P);
        assert_eq!(t, 21 * P);
    }

    #[test]
    fn when_no_sync0_passed_or_the_frame_was_lost_expect_the_time_asked_and_no_jump_later() {
        let (_, anchor) = date_reading(None, Some(SYS), 10 * P, P);
        // The same inputs again (no pulse between the two frames): the time asked.
        let (t, anchor) = date_reading(anchor, Some(SYS), 11 * P, P);
        assert_eq!((t, anchor), (11 * P, Some((SYS, 11 * P))));
        // A lost frame: the time asked, the anchor kept.
        let (t, kept) = date_reading(anchor, None, 12 * P, P);
        assert_eq!((t, kept), (12 * P, anchor));
        // The next frame counts its pulses from the last one seen: two, so 13 ms.
        let (t, _) = date_reading(kept, Some(SYS + 2 * P), 13 * P, P);
        assert_eq!(t, 13 * P);
    }

    #[test]
    fn when_encoding_the_process_data_expect_the_mapping_order_little_endian() {
        assert_eq!(
            outputs_bytes(0x000F, -300, MODE_CST),
            [0x0F, 0, 0xD4, 0xFE, 10]
        );
        let b = [
            0x27, 0x02, 1, 0, 0, 0x80, 0xFF, 0xFF, 0xFF, 0xFF, 0x10, 0x00,
        ];
        assert_eq!(
            DriveInputs::from_bytes(&b),
            Some(DriveInputs {
                statusword: 0x0227,
                position: i32::MIN + 1,
                velocity: -1,
                torque: 16
            })
        );
        assert_eq!(DriveInputs::from_bytes(&b[..11]), None);
        // The mapped sizes are the entries' bits.
        let bits = |e: &[u32]| e.iter().map(|v| (v & 0xFF) as usize).sum::<usize>() / 8;
        assert_eq!(bits(&RXPDO_ENTRIES), RXPDO_LEN);
        assert_eq!(bits(&TXPDO_ENTRIES), TXPDO_LEN);
        assert_eq!(expected_wkc(3), 9);
    }

    #[test]
    fn when_the_interface_does_not_exist_expect_no_interface() {
        assert!(matches!(
            check_interface("nosuchif0"),
            Err(EthercatError::NoInterface(_))
        ));
        assert!(matches!(
            check_interface("a/b"),
            Err(EthercatError::NoInterface(_))
        ));
        check_interface("lo").unwrap();
    }
}
