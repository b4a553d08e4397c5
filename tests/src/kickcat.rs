//! CiA 402 drives nobody on this project wrote, for the EtherCAT tests: KickCAT's
//! `network_simulator` (`../shared/tools/kickcat_sim`, README there), software EtherCAT slave
//! controllers built from a vendor's ESI (Ingenia EVS-NET-01), each with KickCAT's CiA 402
//! motor (`Ds402Motor.h`: `accel = (target_torque * torque_scale - friction * vel) /
//! inertia` in the drive's raw units, stepped once per frame served by `motor_cycle_ms`).
//!
//! [`simulator`] is the kit built by `tests/setup.sh` into `target/kickcat_sim` ([`crate::kits`]:
//! its `install.sh`, apt's cmake, g++, nlohmann-json3-dev, libtinyxml2-dev; root), and panics
//! with the reason when it cannot be built: the tests never skip it.
//!
//! [`delta_joint_motors`]: each axis behaves like one joint of the Delta robot as its drive
//! sees it (module docs of the function: the values and why).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;

use delta_core::config::StackConfig;

use crate::{TempDir, VethPair, send_signal};

/// The workspace's root directory.
fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The kit as shipped (read-only): `$DELTA_KICKCAT_SIM_SRC`, else `../shared/tools/kickcat_sim`
/// beside the repository.
pub fn kit_source() -> PathBuf {
    std::env::var_os("DELTA_KICKCAT_SIM_SRC").map_or_else(
        || repo_root().join("../shared/tools/kickcat_sim"),
        PathBuf::from,
    )
}

/// The vendor's ESI the emulated drives are built from (unmodified).
pub fn esi() -> PathBuf {
    kit_source().join("kickcat/simulation/slave_configs/ecat402-drive.xml")
}

/// The simulator binary, `target/kickcat_sim/network_simulator` ([`crate::kits`] builds it);
/// panics with the reason when it cannot be built.
pub fn simulator() -> &'static Path {
    static SIM: OnceLock<PathBuf> = OnceLock::new();
    SIM.get_or_init(|| {
        let bin = repo_root().join("target/kickcat_sim/network_simulator");
        if !bin.is_file() {
            crate::kits::ensure();
        }
        assert!(
            bin.is_file(),
            "KickCAT's simulator is not at {} after tests/setup.sh",
            bin.display()
        );
        bin
    })
}

/// KickCAT's motor of one drive (the JSON keys of its slave config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motor {
    /// `motor_inertia`: per mille of rated torque per count/s^2.
    pub inertia: f64,
    /// `motor_friction`: per mille per count/s.
    pub friction: f64,
    /// `motor_torque_scale`: 1, so the drive's torque actual 0x6077 reads the target torque.
    pub torque_scale: f64,
    /// `motor_cycle_ms`: the motor is stepped this long per frame served; the driver sends two
    /// frames a period (the sampling frame and the torque frame).
    pub cycle_ms: f64,
}

/// The three motors so that each axis behaves like one joint of the Delta robot of `cfg`
/// seen at its drive, in the drive's units (counts, per mille of rated torque) through the
/// axis's scale (`hardware.ethercat.axes[i]`: `counts_per_rev`, `gear_ratio`,
/// `rated_torque_mnm`):
///
/// - inertia: the diagonal `M_ii` of the joint-space mass matrix at the parked pose, where
///   the motors start ([`stack_toml`]) and `supervisor ethercat check` measures
///   (`delta_core::dynamics`, the nominal model: I_arm plus the plate and forearms reflected
///   through J): the joint moved alone.
///   `motor_inertia = M_ii x rad_per_count / nm_per_permille`;
/// - friction: the plant's viscous friction (`plant.viscous_friction_nms_per_rad`, 0.02 N m
///   s/rad), the same way; KickCAT has no Coulomb friction;
/// - torque scale 1 (the 0x6077 it reports is then the target torque 0x6071).
///
/// What KickCAT's motor lacks, and the robot has: gravity (the controller's model
/// compensates about 0.4-0.6 N m per joint at the start that is not there: its integral terms
/// take it out), the coupling of the joints (the off-diagonal M, C qd), the joint stops.
pub fn delta_joint_motors(cfg: &StackConfig) -> [Motor; 3] {
    let q = delta_core::Vector3::from(delta_core::params::PARKED_Q_RAD);
    let m = delta_core::dynamics::DeltaModel::new(&cfg.robot)
        .mass_matrix(&q)
        .expect("the mass matrix at the parked pose");
    [0, 1, 2].map(|i| {
        let a = &cfg.hardware.ethercat.axes[i];
        let rad_per_count = std::f64::consts::TAU / (f64::from(a.counts_per_rev) * a.gear_ratio);
        let nm_per_permille = f64::from(a.rated_torque_mnm) * 1e-6 * a.gear_ratio;
        Motor {
            inertia: m[(i, i)] * rad_per_count / nm_per_permille,
            friction: cfg.plant.viscous_friction_nms_per_rad * rad_per_count / nm_per_permille,
            torque_scale: 1.0,
            cycle_ms: 0.5,
        }
    })
}

/// The rated torque KickCAT's drives report (0x6076 of the ESI), mN m.
pub const RATED_TORQUE_MNM: u32 = 1000;

/// The `[hardware.ethercat]` and `[realtime]`/`[safety]` settings of a stack on KickCAT's
/// drives (TOML), the axes at bus positions 0-2:
///
/// - `rated_torque_mnm = 1000` (the drives' 0x6076) and `max_torque_permille = 3000` (30 N m
///   at the joint with the default gear 10, above the gate's 23 N m);
/// - `sync_mode = "sm"`: KickCAT's ESC keeps its SYNC0 registers as written and runs its
///   drive at each frame (the driver refuses its SYNC0, `auto`, with the diagnosis);
/// - `zero_offset_rad`: the motors start at raw position 0, which then reads the parked pose
///   (`delta_core::params::PARKED_Q_RAD`, where a real robot rests): every run holds it,
///   approaches the path's start, settles, and only then runs the task (issue 21's phases);
/// - the cycle's frame deadline of the defaults (500 us), although KickCAT is slow: it serves
///   a frame in 67-302 us on average and up to 2.5 ms (PLATFORM.md; a real ESC answers in
///   microseconds). Measured 2026-12-25 on this VM (the 4 s run of
///   `ethercat_kickcat`, about 6600 periods, another engineer's build beside it): 500 us lost
///   13, 21 and 42 frames per run (longest run 2-3 periods, far below the 20 that fault); 900
///   us lost 6 and 24 (longest run 4-6). Each lost frame is a missed cycle the plant counts;
///   a longer deadline buys nothing here;
/// - because of KickCAT's slow frames, the controller's wait for its sample 900 us and the
///   deadline 1500 us.
pub fn stack_toml(extra_axis: &str) -> String {
    let q = delta_core::params::PARKED_Q_RAD;
    let mut s = String::from(
        "[realtime]\nsensor_wait_us = 900\n[safety]\ndeadline_us = 1500\n\
         [hardware.ethercat]\nsync_mode = \"sm\"\n",
    );
    for (i, q) in q.iter().enumerate() {
        s += &format!(
            "[[hardware.ethercat.axes]]\nslave_position = {i}\nrated_torque_mnm = \
             {RATED_TORQUE_MNM}\nmax_torque_permille = 3000\nzero_offset_rad = {q}\n{extra_axis}"
        );
    }
    s
}

/// KickCAT's drives on the drives' end of a veth pair, stopped (SIGTERM) on drop.
#[derive(Debug)]
pub struct Drives {
    child: Option<Child>,
    /// The slave configs (JSON) live here.
    _dir: TempDir,
}

impl Drives {
    /// Three drives of the unmodified ESI, their motors `motors`, on `veth`'s drives' end (in
    /// its namespace); waits until the simulator has its socket.
    pub fn spawn(veth: &VethPair, motors: &[Motor; 3]) -> Self {
        Self::spawn_configs(veth, motors, &[None, None, None])
    }

    /// One device per motor of `motors`, in bus order: a drive of the unmodified ESI with
    /// that motor, or, where `others[i]` is given, the KickCAT slave config it names (another
    /// device).
    pub fn spawn_configs(veth: &VethPair, motors: &[Motor], others: &[Option<PathBuf>]) -> Self {
        let dir = TempDir::new(&format!("kickcat-{}", veth.slave));
        let configs: Vec<PathBuf> = motors
            .iter()
            .enumerate()
            .map(|(i, m)| {
                if let Some(Some(other)) = others.get(i) {
                    return other.clone();
                }
                let p = dir.path(&format!("axis{i}.json"));
                let json = serde_json::json!({
                    "esi": esi(),
                    "ds402_motor": true,
                    "motor_cycle_ms": m.cycle_ms,
                    "motor_inertia": m.inertia,
                    "motor_friction": m.friction,
                    "motor_torque_scale": m.torque_scale,
                });
                std::fs::write(&p, json.to_string()).expect("write a KickCAT slave config");
                p
            })
            .collect();
        // SCHED_FIFO 90, as `virtual_drive` takes: hardware answers within
        // microseconds whatever the host runs (the simulator sleeps in recv between frames).
        let mut child = Command::new("ip")
            .args(["netns", "exec", &veth.netns, "chrt", "-f", "90"])
            .arg(simulator())
            .args(["-i", &veth.slave, "-s"])
            .args(&configs)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("ip netns exec ... network_simulator");
        // It builds the slaves from the ESI (about 0.3 s here), then opens its socket and
        // serves at once: ready when the socket is bound.
        veth.wait_for_slave_socket(
            &mut child,
            "KickCAT's network_simulator",
            std::time::Duration::from_secs(20),
        );
        Self {
            child: Some(child),
            _dir: dir,
        }
    }

    /// A KickCAT slave config of its own simulator folder: a simple I/O device
    /// (`sim_simple_slave.bin`, "KickCAT 32+32 Sim 1", no mailbox), written to `dir`.
    pub fn simple_io_config(dir: &TempDir) -> PathBuf {
        let p = dir.path("simple-io.json");
        let bin = kit_source().join("kickcat/simulation/sim_simple_slave.bin");
        std::fs::write(&p, serde_json::json!({ "eeprom": bin }).to_string())
            .expect("write a KickCAT slave config");
        p
    }

    /// Stops it (SIGTERM) and returns what it printed on stderr.
    pub fn finish(mut self) -> String {
        let c = self.child.take().expect("child");
        send_signal(c.id(), libc::SIGTERM);
        let out = c.wait_with_output().expect("wait network_simulator");
        String::from_utf8_lossy(&out.stderr).into_owned()
    }
}

impl Drop for Drives {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            send_signal(c.id(), libc::SIGTERM);
            let _ = c.wait();
        }
    }
}
