//! `plant_sim virtual-drive --interface IF [--axes 3] [--config FILE] [--drive-fault-after-ms N]
//! [--device-type 0xHEX] [--pdo configurable|fixed|refuse|refuse-no-torque] [--refuse-op]
//! [--stall-at-frame N | --stall-after-ms A] [--stall-ms M] [--drop-frames-after-ms A
//! --drop-frames N] [--start-in-fault]
//! [--start-pose parked|start|Q1,Q2,Q3]`: test equipment.
//! Three virtual CiA 402 drives on EtherCAT (the emulator of [`super`])
//! answering the frames on `IF` (one end of a veth pair), moving the simulated Delta robot of
//! the configuration. Runs until SIGTERM or SIGINT, then prints what each drive saw. Used by
//! `tests/tests/ethercat_stack.rs` and `ethercat_faults.rs` to run `supervisor run --plant
//! ethercat` over real frames without hardware.
//!
//! Where the robot starts, at rest, its brakes on (`--start-pose`): `parked` (the default,
//! `delta_core::params::PARKED_Q_RAD`, a pose a real robot rests in), `start` (the task's start
//! pose, as the paper's protocol assumes), or three joint angles in rad. Without the flag,
//! `plant.initial_q_rad` of the configuration, if set, else `parked`. A pose outside the joint
//! stops, or without kinematics, exits 2.
//!
//! The faults and foreign drives:
//! - `--drive-fault-after-ms N`: drive 1 goes to Fault N ms after the three drives first
//!   reached Operation enabled, and stays there. The frame that first carried it is printed
//!   (`drive 1 fault injected at monotonic_ns=T frame=F`, T on CLOCK_MONOTONIC, the stack's
//!   time base).
//! - `--device-type 0xHEX`: every drive reports this device type (0x1000).
//! - `--pdo fixed`: the drives accept the mapping SDOs but keep a fixed mapping of their own
//!   (TxPDO without torque actual, 10 bytes); `--pdo refuse`: the same fixed mapping, read
//!   only (the writes aborted with 0x06010002, the SII claims no PDO configuration);
//!   `--pdo refuse-no-torque`: as `refuse`, its RxPDO without the target torque 0x6071.
//! - `--refuse-op`: the ESCs stay in SAFE-OP (AL status code 0x001D) when OP is requested.
//! - `--start-in-fault`: drive 1 starts in Fault, its cause gone (a fault reset clears it).
//! - `--stall-at-frame N --stall-ms M`: the answer to the N-th frame received (from 0) comes
//!   M ms late, once (a stall of the host); printed as `frame N answered M ms late`.
//!   `--stall-after-ms A --stall-ms M`: the same for the first frame A ms after the three
//!   drives first reached Operation enabled (a stall mid-run), printed with its time too
//!   (`stall at monotonic_ns=T frame=F`).
//! - `--drop-frames-after-ms A --drop-frames N`: from the first sampling frame A ms after the
//!   three drives first reached Operation enabled, N frames in a row are not answered (lost
//!   on the wire, the link up), once; printed as `dropped N frames from monotonic_ns=T
//!   frame=F`.
//!
//! On exit, per drive (stderr): `drive P: last controlword 0xCCCC, enable operation seen
//! B, max |target torque| N per mille, state S, controlwords [..]`.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

use delta_core::config::StackConfig;
use delta_core::params::PARKED_Q_RAD;

use crate::virtual_drive::{self, StallAt};

static STOP: AtomicBool = AtomicBool::new(false);

/// `--start-pose`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum StartPose {
    /// `delta_core::params::PARKED_Q_RAD`.
    Parked,
    /// The task's start pose.
    Start,
    /// Joint angles, rad.
    Joints([f64; 3]),
}

impl StartPose {
    fn parse(v: &str) -> Result<Self, (u8, String)> {
        match v {
            "parked" => return Ok(Self::Parked),
            "start" => return Ok(Self::Start),
            _ => {}
        }
        let bad = || {
            (
                2,
                format!(
                    "--start-pose {v:?}: parked, start, or three finite joint angles in rad \
                     (Q1,Q2,Q3)"
                ),
            )
        };
        let q: Vec<f64> = v
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        match q.as_slice() {
            [a, b, c] if q.iter().all(|x| x.is_finite()) => Ok(Self::Joints([*a, *b, *c])),
            _ => Err(bad()),
        }
    }
}

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Runs the emulator with `args` (the arguments after `virtual-drive`) until SIGTERM or
/// SIGINT. Exit codes: 0 done, 1 the socket could not be opened, 2 bad arguments.
pub fn main_with_args(args: &[String]) -> ExitCode {
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            eprintln!("{PREFIX}: {msg}");
            ExitCode::from(code)
        }
    }
}

/// The prefix of every line it prints.
const PREFIX: &str = "plant_sim virtual-drive";

fn run(args: &[String]) -> Result<(), (u8, String)> {
    let mut interface = None;
    let mut config = None;
    let mut fault_after = None;
    let mut device_type = None;
    let mut pdo = virtual_drive::PdoMode::Configurable;
    let mut refuse_op = false;
    let mut start_in_fault = false;
    let mut stall_at: Option<StallAt> = None;
    let mut stall_ms: Option<u64> = None;
    let mut start_pose: Option<StartPose> = None;
    let mut drop_after: Option<u64> = None;
    let mut drop_count: Option<u64> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || {
            it.next()
                .cloned()
                .ok_or_else(|| (2, format!("{a} needs a value")))
        };
        match a.as_str() {
            "--interface" => interface = Some(value()?),
            "--config" => config = Some(value()?),
            "--drive-fault-after-ms" => {
                let v = value()?;
                let ms: u64 = v
                    .parse()
                    .map_err(|_| (2, format!("--drive-fault-after-ms {v:?}: not a number")))?;
                fault_after = Some(Duration::from_millis(ms));
            }
            "--device-type" => {
                let v = value()?;
                let hex = v.trim_start_matches("0x").trim_start_matches("0X");
                device_type = Some(
                    u32::from_str_radix(hex, 16)
                        .map_err(|_| (2, format!("--device-type {v:?}: not a hex u32")))?,
                );
            }
            "--pdo" => {
                pdo = match value()?.as_str() {
                    "configurable" => virtual_drive::PdoMode::Configurable,
                    "fixed" => virtual_drive::PdoMode::Fixed,
                    "refuse" => virtual_drive::PdoMode::Refuse,
                    "refuse-no-torque" => virtual_drive::PdoMode::RefuseNoTorque,
                    other => {
                        return Err((
                            2,
                            format!(
                                "--pdo {other:?}: one of configurable, fixed, refuse, \
                                 refuse-no-torque"
                            ),
                        ));
                    }
                }
            }
            "--refuse-op" => refuse_op = true,
            "--start-pose" => start_pose = Some(StartPose::parse(&value()?)?),
            "--start-in-fault" => start_in_fault = true,
            "--drop-frames-after-ms" | "--drop-frames" => {
                let v = value()?;
                let n: u64 = v
                    .parse()
                    .map_err(|_| (2, format!("{a} {v:?}: not a number")))?;
                if a == "--drop-frames" {
                    drop_count = Some(n);
                } else {
                    drop_after = Some(n);
                }
            }
            "--stall-at-frame" | "--stall-after-ms" | "--stall-ms" => {
                let v = value()?;
                let n: u64 = v
                    .parse()
                    .map_err(|_| (2, format!("{a} {v:?}: not a number")))?;
                match a.as_str() {
                    "--stall-ms" => stall_ms = Some(n),
                    "--stall-at-frame" => stall_at = Some(StallAt::Frame(n)),
                    _ => stall_at = Some(StallAt::AfterEnabled(Duration::from_millis(n))),
                }
            }
            "--axes" => {
                let v = value()?;
                if v != "3" {
                    return Err((
                        2,
                        format!("--axes {v:?}: the emulator has the Delta robot's 3 axes only"),
                    ));
                }
            }
            other => return Err((2, format!("unknown argument {other:?}"))),
        }
    }
    let interface = interface.ok_or((2, "--interface IF is required".to_string()))?;
    let stall = match (stall_at, stall_ms) {
        (Some(n), Some(ms)) => Some((n, Duration::from_millis(ms))),
        (None, None) => None,
        _ => {
            return Err((
                2,
                "--stall-ms goes with --stall-at-frame or --stall-after-ms".to_string(),
            ));
        }
    };
    let drop_frames = match (drop_after, drop_count) {
        (Some(ms), Some(n)) => Some((Duration::from_millis(ms), n)),
        (None, None) => None,
        _ => {
            return Err((
                2,
                "--drop-frames-after-ms and --drop-frames go together".to_string(),
            ));
        }
    };
    let mut cfg = match config {
        Some(p) => {
            StackConfig::from_file(std::path::Path::new(&p)).map_err(|e| (2, e.to_string()))?
        }
        None => StackConfig::default(),
    };
    cfg.plant.initial_q_rad = match (start_pose, cfg.plant.initial_q_rad) {
        (Some(StartPose::Parked), _) | (None, None) => Some(PARKED_Q_RAD),
        (Some(StartPose::Start), _) => None,
        (Some(StartPose::Joints(q)), _) => Some(q),
        (None, q) => q,
    };
    if cfg.plant.initial_q_rad.is_some() {
        cfg.plant.initial_offset_m = [0.0; 3];
    }
    delta_core::plant::Plant::new(&cfg).map_err(|e| {
        (
            2,
            format!("--start-pose: the robot cannot start there: {e}"),
        )
    })?;
    let fd = virtual_drive::raw_socket(&interface)
        .map_err(|e| (1, format!("raw socket on {interface}: {e}")))?;
    // Hardware answers within microseconds whatever the host runs: the stand-in gets
    // SCHED_FIFO above the stack (it sleeps in recv between frames), when permitted.
    let param = libc::sched_param { sched_priority: 90 };
    // SAFETY: plain syscall on this thread with a valid parameter.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        eprintln!("{PREFIX}: no SCHED_FIFO (runs at normal priority)");
    }
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic (async-signal-safe).
    unsafe {
        libc::signal(libc::SIGTERM, handler);
        libc::signal(libc::SIGINT, handler);
    }
    let mut bus = virtual_drive::Bus::with_robot(&cfg);
    for s in &mut bus.slaves {
        if let Some(t) = device_type {
            s.set_device_type(t);
        }
        s.set_pdo_mode(pdo);
        s.refuse_op = refuse_op;
    }
    if start_in_fault {
        bus.slaves[1].fault();
    }
    eprintln!("{PREFIX}: three drives on {interface}");
    let faults = AtomicU32::new(0);
    let schedule = virtual_drive::Schedule {
        faults_after: fault_after.map(|d| (d, virtual_drive::inject::DRIVE1_FAULT)),
        stall,
        drop_frames,
    };
    let bus = virtual_drive::serve_with(fd, bus, &STOP, &faults, schedule);
    eprintln!("{PREFIX}: {} frames", bus.frames);
    if let Some(r) = bus.robot_stats() {
        eprintln!(
            "{PREFIX}: robot: {} process data frames ({} more than 1.5 periods after the last, \
             longest gap {} us), {} input latches, frames after their latch by p50 {} us, \
             moving {:.3} s, held by the brakes {:.3} s, {} integration steps refused; \
             outputs taken at {} SYNC0s in operation, {} of them without a torque frame since \
             the last",
            r.frames,
            r.late_frames,
            r.longest_gap_ns / 1000,
            r.latches,
            r.latch_to_frame_p50_us()
                .map_or_else(|| "-".to_string(), |v| v.to_string()),
            r.moving_s,
            r.braked_s,
            r.refused_steps,
            r.outputs_taken,
            r.outputs_without_torque_frame,
        );
    }
    if let Some((n, d)) = bus.stalled {
        eprintln!("{PREFIX}: frame {n} answered {} ms late", d.as_millis());
    }
    if let Some(m) = bus.stalled_at {
        eprintln!(
            "{PREFIX}: stall at monotonic_ns={} frame={}",
            m.monotonic_ns, m.frame
        );
    }
    if let Some(m) = bus.dropped_at {
        eprintln!(
            "{PREFIX}: dropped {} frames from monotonic_ns={} frame={}",
            bus.dropped, m.monotonic_ns, m.frame
        );
    }
    if let Some(m) = bus.drive1_fault_at {
        eprintln!(
            "{PREFIX}: drive 1 fault injected at monotonic_ns={} frame={}",
            m.monotonic_ns, m.frame
        );
    }
    for (p, s) in bus.slaves.iter().enumerate() {
        eprintln!(
            "{PREFIX}: drive {p}: last controlword {:#06x}, enable operation seen {}, \
             max |target torque| {} per mille, state {:?}, controlwords {:04x?}",
            s.cw_history.last().copied().unwrap_or(0),
            s.enable_operation_seen,
            s.max_abs_target,
            s.state(),
            s.cw_history,
        );
    }
    Ok(())
}
