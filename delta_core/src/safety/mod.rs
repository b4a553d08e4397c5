//! The supervisor's safety decisions, pure: no I/O, no clock reads, no allocation per step.
//!
//! - [`limiter`]: the per-command torque limiter (`Gate::check`: finite values, the per-joint
//!   limit and its fault tolerance), the safe-stop torque and the stable fault codes
//!   ([`FaultReason`]).
//! - [`monitor`]: the [`Monitor`], a state machine fed by what the gate observes (a command k
//!   with its time stamps, a sensor sample, a tick at `now_ns`, a process death, a stop request,
//!   an e-stop). It holds the deadline streak, the liveness checks (dead or silent controller,
//!   silent plant), the latch and the safe-stop timing, and returns what to send: forward the
//!   gated torque, send the safe-stop torque, or turn the torque off.
//!
//! - [`transitions`]: the gate's check of every phase transition the controller announces,
//!   against its own plan of the run (`phase-sequence` when refused).
//! - [`watchdog`]: the plant's watchdog, the last line of defence: no fresh gated torque for
//!   `plant.watchdog_periods` turns the torque off, on the plant's own clock; and
//!   [`limiter::plant_clamp_nm`], the plant's own clamp of every torque to the limit.
//!
//! Who runs them: the gate crate's loops (`gate/src/realtime.rs`, `lockstep.rs`, thin I/O
//! around the monitor), the in-process simulation ([`crate::sim`]), and the plant process
//! (`plant_sim::cycle`: the watchdog and the clamp). Every rule has this one home;
//! docs/SAFETY.md points to each.
//!
//! Time is in nanoseconds in both clocks: the realtime gate passes the monotonic clock, the
//! lockstep gate and the simulation pass `k * period` for cycle k.

pub mod limiter;
pub mod monitor;
pub mod transitions;
pub mod watchdog;

pub use limiter::{FaultReason, Gate, GateOutput, GateVerdict, safe_stop_torque};
pub use monitor::{
    Action, Counts, Fault, Input, Monitor, MonitorConfig, Notes, Phase, Step, StopCategory,
};

/// The monitor's time constants (one place; the configurable ones are in
/// [`crate::config::SafetyConfig`]).
pub mod timing {
    /// realtime: after the last cycle's deadline the gate waits this much longer for late
    /// commands before it ends a run that did not complete every cycle, ns.
    pub const RUN_END_GRACE_NS: u64 = 20_000_000;

    /// lockstep: the gate waits for a peer in slices of this length; deaths, stop requests and
    /// the peer timeouts are looked at between slices, ns.
    pub const LOCKSTEP_WAIT_SLICE_NS: u64 = 50_000_000;

    /// lockstep, during a safe stop: no sensor sample for this long (wall time) means the
    /// plant is gone, and the gate ends the run, ns.
    pub const LOCKSTEP_PLANT_TIMEOUT_NS: u64 = 2_000_000_000;
}
