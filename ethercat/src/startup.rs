//! The driver's start-up, before any cycle: the bus from discovery to OP requested
//! ([`start`]), one step per function, each refusal naming the drive (`EthercatError`).
//!
//! 1. [`Master::open`]: the interface, the frame pump on its own thread (pinned to
//!    `realtime.plant_core`, SCHED_FIFO `hardware.ethercat.txrx_priority`), discovery
//!    (`init_single_group`: the bus to PRE-OP); start-up frames have
//!    `startup_frame_timeout_ms` and `frame_retries` resends.
//! 2. [`locate_axes`]: each axis's drive at its configured position.
//! 3. [`read_drives`]: each is a CiA 402 drive with CoE and CST ([`check_drive`]), its SII
//!    read; the synchronisation chosen from them ([`crate::sync::choose`]).
//! 4. [`set_up_axis`]: per drive, the PDOs, mode CST, the rated torque, the torque limit
//!    ([`crate::setup`]).
//! 5. [`check_mapping`]: PRE-OP with the process data image, its sizes the layouts'.
//! 6. [`bring_up`]: with DC, the clocks put on the host's ([`align_dc_to_host`]), SYNC0
//!    configured and checked to run ([`check_dc_runs`]); then SAFE-OP, then OP requested.
//!
//! Allocates; nothing here runs in the cycle.

use std::time::Duration;

use delta_core::config::{ETHERCRAB_EPOCH_OFFSET_NS, EthercatConfig, StackConfig};
use ethercrab::subdevice_group::{DcConfiguration, HasDc, PreOp, PreOpPdi};
use ethercrab::{
    DcSync, MainDevice, MainDeviceConfig, PduStorage, RegisterAddress, RetryBehaviour,
    SubDeviceGroup, SubDeviceRef, Timeouts,
};
use futures_lite::future::block_on;

use crate::bus::{Axis, Bus, MAX_SUBDEVICES, MODE_CST, PDI_LEN, PROFILE_402, expected_wkc};
use crate::error::EthercatError;
use crate::identity::DriveId;
use crate::pdo::ProcessLayout;
use crate::probe;
use crate::setup::{self, LimitUse};
use crate::sii::{self, Sii};
use crate::sync::{self, DriveSync, Timing};
use crate::txrx;
use crate::units::AxisScale;

const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

/// ethercrab's frame storage: one per process ([`PduStorage::try_split`] succeeds once).
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();
/// SYNC0 starts this long after it is configured (ethercrab's start delay).
const SYNC0_START_DELAY: Duration = Duration::from_millis(100);
/// The two reads of the DC checks ([`sync::check_clock`], [`sync::check_pulses`]) are this
/// far apart.
const DC_CHECK_INTERVAL: Duration = Duration::from_millis(30);

/// The group in PRE-OP, before and after the process data image is made.
type GroupPreOp = SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, ethercrab::DefaultLock, PreOp>;
type GroupPreOpPdi = SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, ethercrab::DefaultLock, PreOpPdi>;

/// What the start-up hands the driver: the bus in OP requested and what it found.
pub(crate) struct Started {
    pub(crate) md: &'static MainDevice<'static>,
    pub(crate) bus: Bus,
    pub(crate) axes: [Axis; 3],
    pub(crate) ids: [DriveId; 3],
    pub(crate) layouts: [ProcessLayout; 3],
    pub(crate) expected_wkc: u16,
    pub(crate) timing: Timing,
    /// The timing line of the exit line.
    pub(crate) timing_text: String,
    /// The drives latch their inputs this long after each SYNC0 (none: as the frame passes,
    /// or no drive has a clock).
    pub(crate) latch_after_sync0_ns: Option<u64>,
}

/// The bus of `cfg.hardware.ethercat` from discovery to OP requested (module docs).
pub(crate) fn start(cfg: &StackConfig) -> Result<Started, EthercatError> {
    let e = &cfg.hardware.ethercat;
    let master = Master::open(cfg)?;
    let all_ids = master.ids();
    let Master { md, mut group } = master;
    let (axes, ids) = locate_axes(e, &all_ids)?;
    for mut sd in group.iter_mut(md) {
        sd.set_dc_sync(DcSync::Disabled);
    }
    let (drive_sync, facts) = read_drives(md, &group, &axes, &ids)?;
    let decision =
        sync::choose(e.sync_mode, &drive_sync).map_err(|r| EthercatError::Sync(r.to_string()))?;
    for w in &decision.warnings {
        tracing::warn!("EtherCAT: {w}");
    }
    let timing = decision.timing;
    let latch_after_sync0_ns = timing.latch_after_sync0_ns(e, cfg.run.period_ns);
    let mut layouts = [ProcessLayout::standard(); 3];
    for (i, layout) in layouts.iter_mut().enumerate() {
        *layout = set_up_axis(
            cfg,
            md,
            &mut group,
            i,
            (&axes[i], &ids[i], &facts[i]),
            timing,
        )?;
    }
    let group = block_on(group.into_pre_op_pdi(md))
        .map_err(EthercatError::bus("process data mapping (PRE-OP with PDI)"))?;
    check_mapping(md, &group, &axes, &ids, &layouts)?;
    let expected_wkc = expected_wkc(
        group
            .iter(md)
            .map(|sd| (sd.inputs_raw().len(), sd.outputs_raw().len())),
    );
    // ethercrab takes the first drive with a DC unit as the reference clock.
    let has_reference = group.iter(md).any(|sd| sd.dc_support().any());
    let bus = bring_up(
        cfg,
        md,
        group,
        (&axes, &ids, &drive_sync),
        timing,
        &decision.why,
    )?;
    Ok(Started {
        md,
        bus,
        axes,
        ids,
        layouts,
        expected_wkc,
        timing,
        timing_text: format!("timing {timing} ({})", decision.why),
        latch_after_sync0_ns: latch_after_sync0_ns.filter(|_| has_reference),
    })
}

/// Each axis's drive at its configured position (`slave_position`), and its scale.
fn locate_axes(
    e: &EthercatConfig,
    all_ids: &[DriveId],
) -> Result<([Axis; 3], [DriveId; 3]), EthercatError> {
    let found = all_ids.len();
    for (i, a) in e.axes.iter().enumerate() {
        if usize::from(a.slave_position) >= found {
            return Err(EthercatError::MissingDrive {
                axis: i,
                position: a.slave_position,
                found,
                bus: bus_list(all_ids),
            });
        }
    }
    let axes = [0, 1, 2].map(|i| Axis {
        index: usize::from(e.axes[i].slave_position),
        scale: AxisScale::of(&e.axes[i]),
    });
    let ids = axes.map(|a| all_ids[a.index].clone());
    Ok((axes, ids))
}

/// What every axis's device is and supports ([`check_drive`]), and what its synchronisation
/// can be.
fn read_drives(
    md: &'static MainDevice<'static>,
    group: &GroupPreOp,
    axes: &[Axis; 3],
    ids: &[DriveId; 3],
) -> Result<(Vec<DriveSync>, Vec<DriveFacts>), EthercatError> {
    let mut facts = Vec::with_capacity(3);
    for (i, id) in ids.iter().enumerate() {
        let sd = group
            .subdevice(md, axes[i].index)
            .map_err(EthercatError::bus("drive lookup"))?;
        facts.push(check_drive(md, &sd, id)?);
    }
    let drive_sync = (0..3)
        .map(|i| DriveSync {
            id: ids[i].clone(),
            esc_dc: group
                .subdevice(md, axes[i].index)
                .is_ok_and(|sd| sd.dc_support().any()),
            dc_modes: facts[i].sii.dc_modes.clone(),
        })
        .collect();
    Ok((drive_sync, facts))
}

/// Axis `i`'s drive (`axis`, `id`, `facts`) set up: the PDOs, mode CST (0x6060), the rated
/// torque, the torque limit, its DC events; returns where its objects are in its process data.
fn set_up_axis(
    cfg: &StackConfig,
    md: &'static MainDevice<'static>,
    group: &mut GroupPreOp,
    i: usize,
    (axis, id, facts): (&Axis, &DriveId, &DriveFacts),
    timing: Timing,
) -> Result<ProcessLayout, EthercatError> {
    let e = &cfg.hardware.ethercat;
    let a = &e.axes[i];
    let latch_after_sync0_ns = timing.latch_after_sync0_ns(e, cfg.run.period_ns);
    let mut sd = group
        .iter_mut(md)
        .nth(axis.index)
        .ok_or(EthercatError::MissingDrive {
            axis: i,
            position: a.slave_position,
            found: 0,
            bus: String::new(),
        })?;
    let pdos = setup::configure_pdos(&sd, id)?;
    block_on(sd.sdo_write(0x6060, 0, MODE_CST)).map_err(|source| EthercatError::Sdo {
        drive: id.clone(),
        index: 0x6060,
        sub: 0,
        source,
    })?;
    let rated = setup::rated_torque(&sd, id, i, a, e.rated_torque_tolerance_permille)?;
    let limit = setup::torque_limit(&sd, id, i, a)?;
    if limit == LimitUse::None {
        tracing::warn!(
            "EtherCAT: {}",
            setup::no_limit_warning(id, i, a, cfg.safety.torque_limit_nm)
        );
    }
    let unmapped: Vec<String> = pdos
        .layout
        .unmapped()
        .iter()
        .map(|o| format!("{:#06x} {}", o.index, o.name))
        .collect();
    tracing::info!(
        "EtherCAT: {id} (revision {:#010x}, device type {:#010x}) is axis {i}: {}; \
             mode CST (0x6060 = 10); {rated}; torque limit {limit}{}{}",
        id.revision,
        facts.device_type,
        pdos.describe(),
        if limit == LimitUse::None {
            String::new()
        } else {
            format!(" = {} per mille", a.max_torque_permille)
        },
        if unmapped.is_empty() {
            String::new()
        } else {
            format!("; not in its process data: {}", unmapped.join(", "))
        },
    );
    sd.set_dc_sync(match timing {
        // SYNC0: the drives apply the target; SYNC1, this long after it: they latch
        // their inputs (just before the next sampling instant).
        Timing::Sync0Sync1 => DcSync::Sync01 {
            sync1_period: Duration::from_nanos(latch_after_sync0_ns.unwrap_or_default()),
        },
        Timing::Sync0 => DcSync::Sync0,
        Timing::Sm => DcSync::Disabled,
    });
    Ok(pdos.layout)
}

/// The process data image as the layouts say: each drive's input and output sizes.
fn check_mapping(
    md: &'static MainDevice<'static>,
    group: &GroupPreOpPdi,
    axes: &[Axis; 3],
    ids: &[DriveId; 3],
    layouts: &[ProcessLayout; 3],
) -> Result<(), EthercatError> {
    for (i, id) in ids.iter().enumerate() {
        let sd = group
            .subdevice(md, axes[i].index)
            .map_err(EthercatError::bus("drive lookup"))?;
        let (inputs, outputs) = (sd.inputs_raw().len(), sd.outputs_raw().len());
        if inputs != layouts[i].in_len || outputs != layouts[i].out_len {
            return Err(EthercatError::Mapping {
                drive: id.clone(),
                inputs,
                outputs,
                expected_inputs: layouts[i].in_len,
                expected_outputs: layouts[i].out_len,
            });
        }
    }
    Ok(())
}

/// PRE-OP (with the image) to OP requested: with a DC reference clock, the clocks put on the
/// host's and SYNC0 configured and checked first.
fn bring_up(
    cfg: &StackConfig,
    md: &'static MainDevice<'static>,
    group: GroupPreOpPdi,
    (axes, ids, drive_sync): (&[Axis; 3], &[DriveId; 3], &[DriveSync]),
    timing: Timing,
    why: &str,
) -> Result<Bus, EthercatError> {
    let e = &cfg.hardware.ethercat;
    let period = Duration::from_nanos(cfg.run.period_ns);
    let has_reference = group.iter(md).any(|sd| sd.dc_support().any());
    let bus = if has_reference {
        // The DC clocks on the host's, so that the drives' events (and, SM-synchronous, the
        // frames' passage) fall where the loop's instants are.
        let dc_drives: Vec<_> = group.iter(md).filter(|sd| sd.dc_support().any()).collect();
        let alignment = align_dc_to_host(&dc_drives, timing.sync0_after_sample_ns(e))?;
        drop(dc_drives);
        tracing::info!(
            "EtherCAT: timing {} ({}): {}; DC clock {} us off the host's, put on it (dated \
             by a {} us round trip)",
            timing,
            why,
            timing.describe(e),
            alignment.error_ns / 1000,
            alignment.round_trip_ns / 1000,
        );
        let group = block_on(group.configure_dc_sync(
            md,
            DcConfiguration {
                start_delay: SYNC0_START_DELAY,
                sync0_period: period,
                sync0_shift: Duration::ZERO,
            },
        ))
        .map_err(EthercatError::bus("DC SYNC0 configuration"))?;
        check_dc_runs(md, &group, axes, ids, drive_sync, timing, cfg.run.period_ns)?;
        let group =
            block_on(group.into_safe_op(md)).map_err(EthercatError::bus("PRE-OP -> SAFE-OP"))?;
        Bus::Dc(
            block_on(group.request_into_op(md))
                .map_err(EthercatError::bus("SAFE-OP -> OP (request)"))?,
        )
    } else {
        tracing::info!(
            "EtherCAT: timing {} ({}): {}; no drive has a DC clock: readings dated by the \
             time asked",
            timing,
            why,
            timing.describe(e),
        );
        let group =
            block_on(group.into_safe_op(md)).map_err(EthercatError::bus("PRE-OP -> SAFE-OP"))?;
        Bus::Free(
            block_on(group.request_into_op(md))
                .map_err(EthercatError::bus("SAFE-OP -> OP (request)"))?,
        )
    };
    Ok(bus)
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

/// The EtherCAT master of this process, its bus in PRE-OP: the frame pump started, the
/// devices discovered. Start-up only; once per process ([`EthercatError::AlreadyOpen`]).
pub(crate) struct Master {
    pub(crate) md: &'static MainDevice<'static>,
    pub(crate) group: SubDeviceGroup<
        MAX_SUBDEVICES,
        PDI_LEN,
        ethercrab::DefaultLock,
        ethercrab::subdevice_group::PreOp,
    >,
}

impl Master {
    /// Opens the bus of `cfg.hardware.ethercat.interface` up to PRE-OP.
    pub(crate) fn open(cfg: &StackConfig) -> Result<Self, EthercatError> {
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
        let group =
            block_on(md.init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercrab::std::ethercat_now))
                .map_err(EthercatError::bus("discovery (INIT -> PRE-OP)"))?;
        Ok(Self { md, group })
    }

    /// Every device found, named, in bus order.
    pub(crate) fn ids(&self) -> Vec<DriveId> {
        self.group
            .iter(self.md)
            .enumerate()
            .map(|(p, sd)| probe::drive_id(p as u16, &sd))
            .collect()
    }
}

/// The devices found, for [`EthercatError::MissingDrive`].
fn bus_list(ids: &[DriveId]) -> String {
    if ids.is_empty() {
        return String::new();
    }
    let names: Vec<String> = ids.iter().map(ToString::to_string).collect();
    format!(": {}", names.join(", "))
}

/// What [`check_drive`] found of one axis's device.
pub(crate) struct DriveFacts {
    pub(crate) sii: Sii,
    pub(crate) device_type: u32,
}

/// The device at an axis's position is a CiA 402 drive with a CoE mailbox supporting CST
/// (0x6502, when it has it); its SII is read. PRE-OP.
pub(crate) fn check_drive<S: core::ops::Deref<Target = ethercrab::SubDevice>>(
    md: &MainDevice<'_>,
    sd: &SubDeviceRef<'_, S>,
    id: &DriveId,
) -> Result<DriveFacts, EthercatError> {
    // The driver needs the DC op modes of the SII (the rest ethercrab read at discovery).
    let image =
        probe::read_sii(md, sd, Some(&[sii::category::DC])).map_err(|e| EthercatError::Sii {
            drive: id.clone(),
            why: e.to_string(),
        })?;
    let sii = Sii::parse(&image).map_err(|e| EthercatError::Sii {
        drive: id.clone(),
        why: e.to_string(),
    })?;
    if !sii.mailbox.coe() {
        return Err(EthercatError::NotADrive {
            drive: id.clone(),
            why: format!(
                "it has no CoE mailbox (its SII's mailbox protocols: {})",
                if sii.mailbox.0 == 0 {
                    "none".to_string()
                } else {
                    sii.mailbox.names().join(", ")
                }
            ),
        });
    }
    let device_type: u32 = probe::read_required(sd, 0x1000, 0).map_err(|f| EthercatError::Sdo {
        drive: id.clone(),
        index: f.index,
        sub: f.sub,
        source: f.source,
    })?;
    if device_type & 0xFFFF != PROFILE_402 {
        return Err(EthercatError::NotADrive {
            drive: id.clone(),
            why: format!("device type {device_type:#010x}, not profile 402"),
        });
    }
    let modes: Option<u32> =
        probe::read_object(sd, setup::OBJ_SUPPORTED_MODES, 0).map_err(|f| EthercatError::Sdo {
            drive: id.clone(),
            index: f.index,
            sub: f.sub,
            source: f.source,
        })?;
    if let Some(m) = modes
        && m & setup::SUPPORTED_MODE_CST == 0
    {
        return Err(EthercatError::NotADrive {
            drive: id.clone(),
            why: format!(
                "its supported drive modes 0x6502 = {m:#010x} lack cyclic synchronous torque \
                 (bit 9)"
            ),
        });
    }
    Ok(DriveFacts { sii, device_type })
}

/// Checks, for every axis's drive with a DC unit, that its system time runs with the host's
/// clock, and with SYNC0 configured that its next SYNC0 pulse (0x0990) advances; refuses the
/// first that does not ([`EthercatError::DcNotRunning`]). PRE-OP, after SYNC0 was configured
/// (waits for its start).
fn check_dc_runs(
    md: &'static MainDevice<'static>,
    group: &SubDeviceGroup<
        MAX_SUBDEVICES,
        PDI_LEN,
        ethercrab::DefaultLock,
        ethercrab::subdevice_group::PreOpPdi,
        HasDc,
    >,
    axes: &[Axis; 3],
    ids: &[DriveId; 3],
    drives: &[DriveSync],
    timing: Timing,
    period_ns: u64,
) -> Result<(), EthercatError> {
    std::thread::sleep(SYNC0_START_DELAY + 2 * Duration::from_nanos(period_ns));
    // (host ns at the read's middle, 0x0910, 0x0990) per axis, twice.
    let read = |i: usize| -> Result<Option<(u64, u64, u64)>, EthercatError> {
        if !drives[i].esc_dc {
            return Ok(None);
        }
        let sd = group
            .subdevice(md, axes[i].index)
            .map_err(EthercatError::bus("drive lookup"))?;
        let before = delta_rt::clock::monotonic_ns();
        let sys: u64 = block_on(sd.register_read(RegisterAddress::DcSystemTime))
            .map_err(EthercatError::bus("DC check (system time read)"))?;
        let after = delta_rt::clock::monotonic_ns();
        let next: u64 = block_on(sd.register_read(RegisterAddress::DcSyncStartTime))
            .map_err(EthercatError::bus("DC check (next SYNC0 pulse read)"))?;
        Ok(Some((before + (after - before) / 2, sys, next)))
    };
    let first: Vec<_> = (0..3).map(read).collect::<Result<_, _>>()?;
    std::thread::sleep(DC_CHECK_INTERVAL);
    let second: Vec<_> = (0..3).map(read).collect::<Result<_, _>>()?;
    for i in 0..3 {
        let (Some(a), Some(b)) = (first[i], second[i]) else {
            continue;
        };
        let refused = |fault| EthercatError::DcNotRunning {
            drive: ids[i].clone(),
            modes: drives[i].modes(),
            fault,
            mode: timing,
        };
        sync::check_clock([(a.0, a.1), (b.0, b.1)]).map_err(refused)?;
        if timing.uses_sync0() {
            sync::check_pulses([a.2, b.2], [a.1, b.1], period_ns).map_err(refused)?;
        }
    }
    Ok(())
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

/// Moves the DC system time of every DC drive so that SYNC0, started on the system time's
/// grid, fires `sync0_after_sample_ns` after each of the loop's sampling instants (negative:
/// before; [`delta_core::config::ethercat_aligned_t0`]; the host's clock is ethercrab's time,
/// `CLOCK_MONOTONIC` less [`delta_core::config::ETHERCRAB_EPOCH_OFFSET_NS`]), and SYNC1 at its
/// fixed time after SYNC0. Start-up only (PRE-OP, before SYNC0 is configured): the reference
/// clock is read [`DC_ALIGN_READS`] times between two stamps of the host's clock; the read
/// with the shortest round trip dates it at its midpoint. Drift is not corrected.
fn align_dc_to_host<S>(
    drives: &[ethercrab::SubDeviceRef<'_, S>],
    sync0_after_sample_ns: i64,
) -> Result<DcAlignment, EthercatError> {
    let lead_ns = -sync0_after_sample_ns;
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

#[cfg(test)]
mod tests {
    use super::*;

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
