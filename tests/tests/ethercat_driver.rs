//! The EtherCAT driver in this process against virtual drives over real frames: a veth pair
//! (`delta_tests::VethPair`, as root), the emulator (`virtual_drive`) on a thread of
//! this process on the drives' end, `EthercatHardware` (ethercrab) on the master's: the
//! driver's own rules (faults, lost frames, the dead link) judged frame by frame.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

use delta_core::Vector3;
use delta_core::config::{ClockMode, PlantKind, StackConfig};
use ethercat::EthercatHardware;
use ethercat::cia402::State;
use ethercat::driver::fault;
use ethercat::txrx;
use ethercat::units::AxisScale;
use plant_sim::Hardware;

use delta_tests::VethPair;
use virtual_drive::{Bus, LATE_REPLY_MS, inject, raw_socket, serve};

/// A reading, the periods without one read again (bounded: a run of lost frames latches the
/// fault, and the read then gives a reading).
fn read_some(hw: &mut EthercatHardware) -> plant_sim::hardware::Reading {
    loop {
        if let Some(r) = hw.read(0).unwrap() {
            return r;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
#[cfg_attr(
    not(delta_root),
    ignore = "needs root: veth pairs, network namespaces, raw sockets"
)]
fn when_the_driver_runs_virtual_drives_over_veth_expect_enable_torque_following_and_quick_stop() {
    delta_tests::require_root();
    let veth = VethPair::new("d");
    let fd = veth
        .in_netns(|| raw_socket(&veth.slave))
        .expect("raw socket on the emulator's end");
    let stop = Arc::new(AtomicBool::new(false));
    let faults = Arc::new(AtomicU32::new(0));
    let emulator = {
        let (stop, faults) = (Arc::clone(&stop), Arc::clone(&faults));
        std::thread::spawn(move || {
            // Hardware answers within microseconds whatever the host runs: the stand-in gets
            // SCHED_FIFO above the driver's threads, as `virtual_drive` does.
            let param = libc::sched_param { sched_priority: 90 };
            // SAFETY: plain syscall on this thread with a valid parameter.
            unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
            serve(fd, Bus::new(3), &stop, &faults)
        })
    };
    std::thread::sleep(Duration::from_millis(100));

    let mut cfg = StackConfig::default();
    cfg.run.clock = ClockMode::Realtime;
    cfg.hardware.plant = PlantKind::Ethercat;
    cfg.hardware.ethercat.interface = veth.master.clone();
    cfg.realtime.plant_core = None;
    // The lost-frame rule under test: this many periods in a row with a lost frame latch the
    // fault (the default frame deadline). More than the default 20: the emulator is a thread
    // of this process, and only a stall of the host of about 75 ms while it cannot run and
    // the driver can would lose that many in the fault-free part.
    cfg.safety.max_consecutive_misses = 50;
    cfg.plant.watchdog_periods = 60;
    let limit = cfg.safety.max_consecutive_misses;
    cfg.validate().unwrap();

    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut hw = EthercatHardware::open(&cfg).expect("discovery, PDO mapping, DC, SAFE-OP");
        hw.enable(0).expect("OP and Operation enabled");
        assert_eq!(hw.states(), [State::OperationEnabled; 3]);
        let scale = AxisScale::of(&cfg.hardware.ethercat.axes[0]);
        let tau = Vector3::new(2.0, -3.0, 0.5);
        let q0 = read_some(&mut hw).q_rad;
        let mut last = None;
        for k in 0..200u64 {
            // A period without a reading is a lost frame (a stall of the host): a missed
            // cycle; a run of `limit` of them would latch FRAME_LOST, asserted below.
            if let Some(r) = hw.read(k).unwrap() {
                last = Some(r);
            }
            hw.write(&tau, k).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        let r = last.expect("readings");
        assert_eq!(hw.status().fault_code, 0, "no WKC, frame or drive fault");
        // One period's frames lost (the sampling frame and the torque frame): a period
        // without a reading, a missed cycle, not a fault.
        read_some(&mut hw);
        faults.store(inject::DROP_FRAMES, Ordering::Relaxed);
        assert!(
            hw.read(0).unwrap().is_none(),
            "a lost sampling frame: no reading"
        );
        hw.write(&tau, 0).unwrap();
        faults.store(0, Ordering::Relaxed);
        read_some(&mut hw);
        assert_eq!(
            hw.status().fault_code,
            0,
            "one period with lost frames is a missed cycle, not a fault"
        );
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
        // Frames lost with the link up: each a period without a reading, and a run of
        // `limit` periods with one latches FRAME_LOST (not fewer).
        let before = hw.status().fault_code;
        // From a period with a reading (the run counts from 0).
        read_some(&mut hw);
        faults.store(
            inject::DRIVE1_FAULT | inject::DROP_FRAMES,
            Ordering::Relaxed,
        );
        for k in 0..u64::from(limit) {
            // With faults latched already (drive 1's), a period without a frame still gives
            // the last reading, flagged: the fault must reach the gate.
            let r = hw.read(k).unwrap();
            assert!(r.is_some(), "period {k}: the faults' reading, flagged");
            if k + 1 < u64::from(limit) {
                assert_eq!(
                    hw.status().fault_code,
                    before,
                    "period {k} of {limit}: no fault of its own yet"
                );
            }
            hw.write(&tau, k).unwrap();
        }
        assert_ne!(
            hw.status().fault_code & fault::FRAME_LOST,
            0,
            "{limit} periods in a row with a lost frame"
        );
        assert_eq!(
            hw.status().fault_code & fault::LINK_DOWN,
            0,
            "the link is up"
        );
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
        // The link cut (the drives' end set down): a fault at the first lost frame.
        assert!(veth.set_slave_up(false), "ip link set down");
        let r = hw.read(0).unwrap();
        assert!(r.is_some(), "the fault's reading, flagged");
        assert_ne!(
            hw.status().fault_code & fault::LINK_DOWN,
            0,
            "no carrier: the link is dead at the first lost frame"
        );
        // The link back, so that the shutdown reaches the drives (asserted below).
        assert!(veth.set_slave_up(true), "ip link set up");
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
