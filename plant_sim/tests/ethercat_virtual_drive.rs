//! The EtherCAT driver against virtual drives over real frames: a veth pair (created here, as
//! root, with unique names, removed at the end), the emulator of `support/virtual_drive.rs` on
//! one end, `EthercatHardware` (ethercrab) on the other. Without root the test says so and
//! passes vacuously (it cannot create interfaces).

mod support;

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

use delta_core::Vector3;
use delta_core::config::{ClockMode, PlantKind, StackConfig};
use plant_sim::Hardware;
use plant_sim::ethercat::EthercatHardware;
use plant_sim::ethercat::cia402::State;
use plant_sim::ethercat::driver::fault;
use plant_sim::ethercat::txrx;
use plant_sim::ethercat::units::AxisScale;

use support::virtual_drive::{Bus, LATE_REPLY_MS, inject, raw_socket, serve};

/// A veth pair, removed on drop.
struct Veth {
    master: String,
    slave: String,
}

impl Veth {
    fn new() -> Option<Self> {
        let id = std::process::id() % 100_000;
        let v = Self {
            master: format!("ecm{id}a"),
            slave: format!("ecm{id}b"),
        };
        let ip = |args: &[&str]| {
            Command::new("ip")
                .args(args)
                .stderr(std::process::Stdio::null())
                .status()
                .map(|s| s.success())
                .unwrap_or(false)
        };
        if !ip(&[
            "link", "add", &v.master, "type", "veth", "peer", "name", &v.slave,
        ]) {
            return None;
        }
        for i in [&v.master, &v.slave] {
            let _ = std::fs::write(format!("/proc/sys/net/ipv6/conf/{i}/disable_ipv6"), "1");
            assert!(ip(&["link", "set", i, "up"]), "ip link set {i} up");
        }
        Some(v)
    }
}

impl Drop for Veth {
    fn drop(&mut self) {
        let _ = Command::new("ip")
            .args(["link", "del", &self.master])
            .status();
    }
}

/// `ip` (iproute2) for the veth pair: installed here when the machine lacks it (the test runs
/// as root; a fresh CI machine may not have it).
fn ensure_ip_tool() {
    let has_ip = || {
        Command::new("ip")
            .arg("-V")
            .stdout(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if !has_ip() {
        let _ = Command::new("sh")
            .args([
                "-c",
                "apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
                 --no-install-recommends iproute2",
            ])
            .status();
    }
    assert!(
        has_ip(),
        "ip (iproute2) is needed for the veth pair and could not be installed"
    );
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

#[test]
fn when_the_driver_runs_virtual_drives_over_veth_expect_enable_torque_following_and_quick_stop() {
    if !is_root() {
        eprintln!("SKIPPED: creating a veth pair needs root");
        return;
    }
    ensure_ip_tool();
    let veth = Veth::new().expect("ip link add ... type veth (as root)");
    let fd = raw_socket(&veth.slave).expect("raw socket on the emulator's end");
    let stop = Arc::new(AtomicBool::new(false));
    let faults = Arc::new(AtomicU32::new(0));
    let emulator = {
        let (stop, faults) = (Arc::clone(&stop), Arc::clone(&faults));
        std::thread::spawn(move || serve(fd, Bus::new(3), &stop, &faults))
    };
    std::thread::sleep(Duration::from_millis(100));

    let mut cfg = StackConfig::default();
    cfg.run.clock = ClockMode::Realtime;
    cfg.hardware.plant = PlantKind::Ethercat;
    cfg.hardware.ethercat.interface = veth.master.clone();
    cfg.hardware.ethercat.frame_timeout_us = 20_000;
    cfg.realtime.plant_core = None;
    cfg.validate().unwrap();

    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut hw = EthercatHardware::open(&cfg).expect("discovery, PDO mapping, DC, SAFE-OP");
        hw.enable(0).expect("OP and Operation enabled");
        assert_eq!(hw.states(), [State::OperationEnabled; 3]);
        let scale = AxisScale::of(&cfg.hardware.ethercat.axes[0]);
        let tau = Vector3::new(2.0, -3.0, 0.5);
        let q0 = hw.read(0).unwrap().q_rad;
        let mut last = None;
        for k in 0..200u64 {
            let r = hw.read(k).unwrap();
            hw.write(&tau, k).unwrap();
            last = Some(r);
            std::thread::sleep(Duration::from_millis(1));
        }
        let r = last.unwrap();
        assert_eq!(hw.status().fault_code, 0, "no WKC, frame or drive fault");
        for i in 0..3 {
            // The torque the drives apply is the command to within half a per mille step.
            assert!(
                (r.tau_applied_nm[i] - tau[i]).abs() <= 0.5 * scale.nm_per_permille() + 1e-12,
                "joint {i}: applied {} for {}",
                r.tau_applied_nm[i],
                tau[i]
            );
            // The drives report (0x6077) the torque they apply: the command within half a step.
            let actual = hw.torque_actual_nm()[i];
            assert!(
                (actual - tau[i]).abs() <= 0.5 * scale.nm_per_permille() + 1e-12,
                "joint {i}: torque actual {actual} for {}",
                tau[i]
            );
            // The simulated motors move in the direction of the torque.
            assert!(
                (r.q_rad[i] - q0[i]) * tau[i] > 0.0,
                "joint {i}: moved {} under {}",
                r.q_rad[i] - q0[i],
                tau[i]
            );
        }
        // Faults, one at a time, each latched in fault_code (the loop turns a non-zero code
        // into SENSOR_FLAG_HARDWARE_FAULT, which the gate latches).
        let cycles = |hw: &mut EthercatHardware, n: u64| {
            for k in 0..n {
                hw.read(k).unwrap();
                hw.write(&tau, k).unwrap();
                std::thread::sleep(Duration::from_millis(1));
            }
        };
        faults.store(inject::DRIVE1_FAULT, Ordering::Relaxed);
        cycles(&mut hw, 20);
        let drive1 = (fault::DRIVE_FAULT_AXIS0 | fault::LEFT_OPERATION_AXIS0) << 1;
        assert_eq!(
            hw.status().fault_code,
            drive1,
            "drive 1's fault bit and its leaving OE"
        );
        assert_eq!(hw.states()[1], State::Fault);
        faults.store(
            inject::DRIVE1_FAULT | inject::DRIVE2_NO_PDO,
            Ordering::Relaxed,
        );
        cycles(&mut hw, 5);
        assert_eq!(
            hw.status().fault_code,
            drive1 | fault::WORKING_COUNTER,
            "a drive missing from the process data: the working counter"
        );
        faults.store(
            inject::DRIVE1_FAULT | inject::DROP_FRAMES,
            Ordering::Relaxed,
        );
        cycles(&mut hw, 2);
        assert_ne!(hw.status().fault_code & fault::FRAME_LOST, 0, "lost frames");
        faults.store(inject::DRIVE1_FAULT, Ordering::Relaxed);
        cycles(&mut hw, 5);
        assert_eq!(hw.states()[0], State::OperationEnabled, "the others go on");
        // A reply that comes after its frame (and the frame's resends) timed out matches
        // nothing in flight: it is dropped and counted, and the frames after it still come
        // back (ethercrab's own tx/rx task ends there; CI saw every later frame lost).
        let stray_before = txrx::COUNTERS.stray_replies.load(Ordering::Relaxed);
        let received_before = txrx::COUNTERS.received.load(Ordering::Relaxed);
        faults.store(inject::DRIVE1_FAULT | inject::LATE_REPLY, Ordering::Relaxed);
        cycles(&mut hw, 1);
        std::thread::sleep(Duration::from_millis(2 * LATE_REPLY_MS));
        cycles(&mut hw, 20);
        assert!(
            txrx::COUNTERS.stray_replies.load(Ordering::Relaxed) > stray_before,
            "the late reply was seen and dropped"
        );
        assert!(
            txrx::COUNTERS.received.load(Ordering::Relaxed) >= received_before + 20,
            "the frames after the late reply came back"
        );
        assert_eq!(hw.states()[0], State::OperationEnabled, "the bus goes on");
        hw.disable();
    }));
    stop.store(true, Ordering::Relaxed);
    let bus = emulator.join().unwrap();
    // SAFETY: our descriptor.
    unsafe { libc::close(fd) };
    drop(veth);
    if let Err(p) = result {
        eprintln!(
            "emulator: {} frames, commands by code {:?}",
            bus.frames, bus.commands
        );
        std::panic::resume_unwind(p);
    }
    for (i, s) in bus.slaves.iter().enumerate() {
        let h = &s.cw_history;
        println!(
            "drive {i}: controlwords {h:04x?}, at {:.0} counts, torque {} per mille, {:?}",
            s.pos,
            s.torque,
            s.state()
        );
        // The PDO mapping and the mode, written by SDO in PRE-OP.
        assert_eq!(s.object(0x6060, 0), Some(&[10u8][..]), "drive {i}: CST");
        assert_eq!(s.object(0x1C12, 1), Some(&0x1600u16.to_le_bytes()[..]));
        assert_eq!(s.object(0x1C13, 1), Some(&0x1A00u16.to_le_bytes()[..]));
        assert_eq!(s.object(0x1600, 2), Some(&0x6071_0010u32.to_le_bytes()[..]));
        assert_eq!(s.object(0x1A00, 4), Some(&0x6077_0010u32.to_le_bytes()[..]));
        // Enable: shutdown, switch on, enable operation; exit: quick stop, then disable voltage.
        let at = |w: u16| {
            h.iter()
                .position(|c| *c == w)
                .unwrap_or_else(|| panic!("drive {i}: no {w:#06x} in {h:04x?}"))
        };
        let (sd, so, eo) = (at(0x06), at(0x07), at(0x0F));
        assert!(sd < so && so < eo, "drive {i}: {h:04x?}");
        assert_eq!(
            h.last(),
            Some(&0x0000),
            "drive {i}: ends with disable voltage"
        );
        assert!(
            h.iter().all(|c| c & 0x80 == 0),
            "drive {i}: never a fault reset without a request: {h:04x?}"
        );
        if i == 1 {
            assert_eq!(s.state(), State::Fault, "the faulted drive stays in Fault");
        } else {
            let qs = h.iter().rposition(|c| *c == 0x02).expect("a quick stop");
            assert!(eo < qs, "drive {i}: quick stop after the run: {h:04x?}");
            assert_eq!(s.state(), State::SwitchOnDisabled, "drive {i}");
        }
    }
    println!(
        "emulator: {} frames; datagrams by command code {:?}",
        bus.frames, bus.commands
    );
}
