//! `virtual_drive --interface IF [--axes 3] [--config FILE] [--drive-fault-after-ms N]
//! [--device-type 0xHEX] [--pdo configurable|fixed|refuse|refuse-no-torque] [--refuse-op]
//! [--stall-at-frame N | --stall-after-ms A] [--stall-ms M] [--drop-frames-after-ms A
//! --drop-frames N] [--start-in-fault]
//! [--start-pose parked|start|Q1,Q2,Q3]`: test equipment.
//! Three virtual CiA 402 drives on EtherCAT (the emulator of [`crate`])
//! answering the frames on `IF` (one end of a veth pair), moving the simulated Delta robot of
//! the configuration. Runs until SIGTERM or SIGINT, then prints what each drive saw. Used by
//! `tests/tests/ethercat_stack.rs` and `ethercat_faults.rs` to run `supervisor run --plant
//! ethercat` over real frames without hardware. It prints `three drives on IF` once its socket
//! is open (a test may wait for that line).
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

use clap::{Parser, ValueEnum};
use delta_core::config::StackConfig;
use delta_core::params::PARKED_Q_RAD;

use crate::{Bus, PdoMode, Schedule, StallAt, inject, raw_socket, serve_with};

static STOP: AtomicBool = AtomicBool::new(false);

/// The prefix of every line it prints.
const PREFIX: &str = "virtual_drive";

/// Three virtual EtherCAT CiA 402 drives moving the simulated Delta robot: test equipment
/// (module docs).
#[derive(Debug, Parser)]
#[command(name = "virtual_drive", version, about)]
pub struct Args {
    /// The interface the drives answer on (the drives' end of a veth pair).
    #[arg(long)]
    pub interface: String,
    /// Axes (the emulator has the Delta robot's three only).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(3..=3))]
    pub axes: u8,
    /// The stack configuration whose robot and axes the drives emulate.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Drive 1 goes to Fault this long after the three drives first reached Operation enabled.
    #[arg(long, value_name = "MS")]
    pub drive_fault_after_ms: Option<u64>,
    /// Every drive reports this device type (0x1000), hex.
    #[arg(long, value_parser = parse_hex_u32)]
    pub device_type: Option<u32>,
    /// The drives' PDO mapping.
    #[arg(long, value_enum, default_value_t = Pdo::Configurable)]
    pub pdo: Pdo,
    /// The ESCs stay in SAFE-OP (AL status code 0x001D) when OP is requested.
    #[arg(long)]
    pub refuse_op: bool,
    /// Drive 1 starts in Fault, its cause gone (a fault reset clears it).
    #[arg(long)]
    pub start_in_fault: bool,
    /// The answer to the N-th frame received (from 0) comes `--stall-ms` late, once.
    #[arg(
        long,
        value_name = "N",
        group = "stall_when",
        requires = "stall_ms",
        allow_negative_numbers = true
    )]
    pub stall_at_frame: Option<u64>,
    /// The same for the first frame this long after Operation enabled.
    #[arg(long, value_name = "MS", group = "stall_when", requires = "stall_ms")]
    pub stall_after_ms: Option<u64>,
    /// How late the stalled answer comes (with `--stall-at-frame` or `--stall-after-ms`).
    #[arg(long, value_name = "MS", requires = "stall_when")]
    pub stall_ms: Option<u64>,
    /// From the first sampling frame this long after Operation enabled, `--drop-frames`
    /// frames in a row are not answered, once.
    #[arg(long, value_name = "MS", requires = "drop_frames")]
    pub drop_frames_after_ms: Option<u64>,
    /// How many frames in a row are not answered.
    #[arg(long, value_name = "N", requires = "drop_frames_after_ms")]
    pub drop_frames: Option<u64>,
    /// Where the robot starts, at rest: parked, start, or Q1,Q2,Q3 (rad).
    #[arg(long, value_parser = StartPose::parse)]
    pub start_pose: Option<StartPose>,
}

/// `--pdo`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Pdo {
    /// The driver's own mapping is taken.
    Configurable,
    /// A fixed mapping of their own; the mapping SDOs accepted.
    Fixed,
    /// The same fixed mapping, read only.
    Refuse,
    /// As `refuse`, its RxPDO without the target torque 0x6071.
    RefuseNoTorque,
}

impl From<Pdo> for PdoMode {
    fn from(p: Pdo) -> Self {
        match p {
            Pdo::Configurable => Self::Configurable,
            Pdo::Fixed => Self::Fixed,
            Pdo::Refuse => Self::Refuse,
            Pdo::RefuseNoTorque => Self::RefuseNoTorque,
        }
    }
}

/// `--start-pose`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StartPose {
    /// `delta_core::params::PARKED_Q_RAD`.
    Parked,
    /// The task's start pose.
    Start,
    /// Joint angles, rad.
    Joints([f64; 3]),
}

impl StartPose {
    fn parse(v: &str) -> Result<Self, String> {
        match v {
            "parked" => return Ok(Self::Parked),
            "start" => return Ok(Self::Start),
            _ => {}
        }
        let bad =
            || format!("{v:?}: parked, start, or three finite joint angles in rad (Q1,Q2,Q3)");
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

fn parse_hex_u32(v: &str) -> Result<u32, String> {
    let hex = v.trim_start_matches("0x").trim_start_matches("0X");
    u32::from_str_radix(hex, 16).map_err(|_| format!("{v:?}: not a hex u32"))
}

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Runs the emulator with the process's arguments until SIGTERM or SIGINT. Exit codes: 0
/// done, 1 the socket could not be opened, 2 bad arguments.
pub fn main() -> ExitCode {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            eprintln!("{PREFIX}: {msg}");
            ExitCode::from(code)
        }
    }
}

/// Serves the drives of `args` until a signal, then prints what each drive saw.
pub fn run(args: &Args) -> Result<(), (u8, String)> {
    let cfg = configuration(args)?;
    let fd = raw_socket(&args.interface)
        .map_err(|e| (1, format!("raw socket on {}: {e}", args.interface)))?;
    take_priority_and_signals();
    let bus = drives(args, &cfg);
    eprintln!("{PREFIX}: three drives on {}", args.interface);
    let faults = AtomicU32::new(0);
    let bus = serve_with(fd, bus, &STOP, &faults, schedule(args));
    report(&bus);
    Ok(())
}

/// The configuration the drives emulate, with the robot where `--start-pose` puts it (exit 2
/// when it cannot start there).
fn configuration(args: &Args) -> Result<StackConfig, (u8, String)> {
    let mut cfg = match &args.config {
        Some(p) => StackConfig::from_file(p).map_err(|e| (2, e.to_string()))?,
        None => StackConfig::default(),
    };
    cfg.plant.initial_q_rad = match (args.start_pose, cfg.plant.initial_q_rad) {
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
    Ok(cfg)
}

/// Hardware answers within microseconds whatever the host runs: the stand-in gets SCHED_FIFO
/// above the stack (it sleeps in recv between frames), when permitted; SIGTERM and SIGINT end
/// it.
fn take_priority_and_signals() {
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
}

/// The three drives, as the flags make them.
fn drives(args: &Args, cfg: &StackConfig) -> Bus {
    let mut bus = Bus::with_robot(cfg);
    for s in &mut bus.slaves {
        if let Some(t) = args.device_type {
            s.set_device_type(t);
        }
        s.set_pdo_mode(args.pdo.into());
        s.refuse_op = args.refuse_op;
    }
    if args.start_in_fault {
        bus.slaves[1].fault();
    }
    bus
}

/// The injections the flags ask for.
fn schedule(args: &Args) -> Schedule {
    let stall_at = args.stall_at_frame.map(StallAt::Frame).or(args
        .stall_after_ms
        .map(|ms| StallAt::AfterEnabled(Duration::from_millis(ms))));
    Schedule {
        faults_after: args
            .drive_fault_after_ms
            .map(|ms| (Duration::from_millis(ms), inject::DRIVE1_FAULT)),
        stall: stall_at.zip(args.stall_ms.map(Duration::from_millis)),
        drop_frames: args
            .drop_frames_after_ms
            .map(Duration::from_millis)
            .zip(args.drop_frames),
    }
}

/// What the drives saw (stderr), for the tests.
fn report(bus: &Bus) {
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
    let dropped = format!("dropped {} frames from", bus.dropped);
    let marks = [
        ("stall at", bus.stalled_at),
        (dropped.as_str(), bus.dropped_at),
        ("drive 1 fault injected at", bus.drive1_fault_at),
    ];
    for (what, mark) in marks {
        if let Some(m) = mark {
            eprintln!(
                "{PREFIX}: {what} monotonic_ns={} frame={}",
                m.monotonic_ns, m.frame
            );
        }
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
}
