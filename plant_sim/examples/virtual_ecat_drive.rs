//! `virtual_ecat_drive --interface IF [--config FILE]`: test-only. Three virtual CiA 402
//! drives on EtherCAT (the emulator of `tests/support/virtual_drive.rs`) answering the frames
//! on `IF` (one end of a veth pair), moving the simulated Delta robot of the configuration.
//! Runs until killed. Used by `tests/tests/ethercat_stack.rs` to run `supervisor run --plant
//! ethercat` over real frames without hardware.

#[path = "../tests/support/virtual_drive.rs"]
mod virtual_drive;

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU32};

use delta_core::config::StackConfig;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let Some(interface) = value("--interface") else {
        eprintln!("virtual_ecat_drive: --interface IF is required");
        return ExitCode::from(2);
    };
    let cfg = match value("--config") {
        Some(p) => match StackConfig::from_file(std::path::Path::new(&p)) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("virtual_ecat_drive: {e}");
                return ExitCode::from(2);
            }
        },
        None => StackConfig::default(),
    };
    let fd = match virtual_drive::raw_socket(&interface) {
        Ok(fd) => fd,
        Err(e) => {
            eprintln!("virtual_ecat_drive: raw socket on {interface}: {e}");
            return ExitCode::from(1);
        }
    };
    // Hardware answers within microseconds whatever the host runs: the stand-in gets
    // SCHED_FIFO above the stack (it sleeps in recv between frames), when permitted.
    let param = libc::sched_param { sched_priority: 90 };
    // SAFETY: plain syscall on this thread with a valid parameter.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        eprintln!("virtual_ecat_drive: no SCHED_FIFO (runs at normal priority)");
    }
    eprintln!("virtual_ecat_drive: three drives on {interface}");
    let (stop, faults) = (AtomicBool::new(false), AtomicU32::new(0));
    let bus = virtual_drive::serve(fd, virtual_drive::Bus::with_robot(&cfg), &stop, &faults);
    eprintln!("virtual_ecat_drive: {} frames", bus.frames);
    ExitCode::SUCCESS
}
