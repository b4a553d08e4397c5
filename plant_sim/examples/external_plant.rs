//! A plant process that the supervisor does not start: the minimal driver a hardware author
//! writes, as one `Hardware` impl plus a `main` that opens the plant's ports and runs the
//! library's loop. Run it against `supervisor run --plant external` (README, "An external
//! plant"):
//!
//! ```sh
//! target/release/supervisor run --plant external --clock lockstep --instance demo --no-record
//! cargo run --release -p plant_sim --example external_plant -- --instance demo
//! ```
//!
//! `ExampleDrive` shows the seven calls a drive answers. Its physics is the simulated robot
//! (`SimHardware`), so the run's results are those of `supervisor run --clock lockstep`, bit
//! for bit; a real drive exchanges a bus frame where the comments say so. Lockstep only: in
//! realtime mode the supervisor hands the start time T0 only to the processes it starts.
//!
//! Exit codes: 0 done (or stopped on request), 1 runtime error, 2 bad arguments or config.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use delta_core::Vector3;
use delta_core::config::{ClockMode, StackConfig};
use delta_core::plant::PlantError;
use delta_ipc::{GateIdentity, Peers, Role, StackNode, open_plant_ports};
use plant_sim::{Hardware, Limits, Reading, SimHardware, Status};

/// An external plant for `supervisor run --plant external` (lockstep).
#[derive(Debug, Parser)]
#[command(about)]
struct Args {
    /// Instance name: the same as the supervisor's `--instance`.
    #[arg(long)]
    instance: String,
    /// TOML configuration on top of the embedded defaults: the same as the supervisor's.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Robot time to run, s: the same as the supervisor's `--duration-s` [default: 10].
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    /// The supervisor records (no `--no-record`): wait for the recorder's subscription too.
    #[arg(long)]
    with_recorder: bool,
}

/// The drive of this example: every call a real drive answers, here on the simulated robot.
#[derive(Debug)]
struct ExampleDrive {
    sim: SimHardware,
}

impl Hardware for ExampleDrive {
    type Error = PlantError;

    fn limits(&self) -> Limits {
        // A drive: its rated and maximum torque (CiA 402: 0x6076, 0x6072), its soft limits.
        self.sim.limits()
    }

    fn enable(&mut self, t_ns: u64) -> Result<(), PlantError> {
        // A drive: shutdown -> switch on -> enable operation, with zero target torque.
        self.sim.enable(t_ns)
    }

    fn read(&mut self, t_sample_ns: u64) -> Result<Option<Reading>, PlantError> {
        // A drive: the inputs of the frame exchanged at the sampling instant (position and
        // torque actual), converted to rad and N m; `None` when that frame did not come back
        // in time (a missed cycle).
        self.sim.read(t_sample_ns)
    }

    fn write(&mut self, tau_nm: &Vector3<f64>, t_ns: u64) -> Result<(), PlantError> {
        // A drive: the target torque of the next frame.
        self.sim.write(tau_nm, t_ns)
    }

    fn end_period(&mut self, t_end_ns: u64) -> Result<(), PlantError> {
        // A drive: nothing (its time passes by itself); the simulation integrates.
        self.sim.end_period(t_end_ns)
    }

    fn status(&self) -> Status {
        // A drive: its fault bit and error code (0x603F) as `fault_code`.
        self.sim.status()
    }

    fn disable(&mut self) {
        // A drive: quick stop, then disable voltage.
        self.sim.disable()
    }
}

fn config(args: &Args) -> Result<StackConfig, delta_core::config::ConfigError> {
    let mut cfg = match &args.config {
        Some(p) => StackConfig::from_file(p)?,
        None => StackConfig::default(),
    };
    cfg.run.instance = args.instance.clone();
    cfg.run.clock = ClockMode::Lockstep;
    if let Some(d) = args.duration_s {
        cfg.run.duration_s = d;
    }
    cfg.validate()?;
    Ok(cfg)
}

fn main() -> ExitCode {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    let cfg = match config(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("external_plant: {e}");
            return ExitCode::from(2);
        }
    };
    delta_rt::signal::install_stop_handler();
    let run = || -> Result<plant_sim::PlantReport, Box<dyn std::error::Error>> {
        let mut drive = ExampleDrive {
            sim: SimHardware::new(&cfg)?,
        };
        let node = StackNode::new(&delta_rt::ipc_settings(&cfg), Role::Plant)?;
        let ports = open_plant_ports(&node)?;
        eprintln!(
            "external_plant: instance {:?}, {} cycles (lockstep); waiting for the stack",
            cfg.run.instance,
            cfg.cycles()
        );
        let peers = Peers {
            recorder: args.with_recorder,
        };
        // Started by someone else, not by the supervisor: the gate is the publisher of the
        // node `<instance>.supervisor`, whichever process it is in.
        let gate = GateIdentity::of_instance(&cfg.run.instance);
        Ok(plant_sim::lockstep::run_lockstep(
            &mut drive, &cfg, &ports, peers, &gate,
        )?)
    };
    match run() {
        Ok(r) => {
            println!(
                "external_plant: {} periods, {} torques applied, {} torque gaps, {} torques \
                 refused (not from the gate){}",
                r.cycles,
                r.torques_applied,
                r.torque_gaps,
                r.torques_refused,
                if r.stopped {
                    ", stopped on request"
                } else {
                    ""
                }
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("external_plant: {e}");
            ExitCode::from(1)
        }
    }
}
