//! The [`Hardware`] trait: everything the plant process needs from the robot's actuators and
//! encoders, and nothing of the protocol. [`SimHardware`] implements it with the simulated
//! robot ([`crate::plant::Plant`]); a driver of real drives (the `ethercat` crate) implements
//! it the same way and reuses the plant process's loops (`plant_sim::realtime`,
//! `plant_sim::lockstep`) unchanged: publishing samples, receiving gated torques, the watchdog
//! and the skip-ahead after a stall are theirs, not the hardware's. The trait lives here, below
//! both, so that a driver needs only the model's crate.
//!
//! The calls of one period `[t_k, t_{k+1})`, in order (see `plant_sim::cycle`):
//! 1. [`Hardware::read`] at the sampling instant `t_k`: the encoders and the torque in effect.
//! 2. [`Hardware::write`] once per fresh gated torque, at its arrival: the torque to hold from
//!    then on (zero-order hold).
//! 3. [`Hardware::end_period`] at `t_{k+1}`: the period is over (the simulation integrates the
//!    rest of it; a real drive has nothing to do, its time passes by itself).
//!
//! [`Hardware::enable`] comes before the first period, [`Hardware::disable`] after the last, on
//! every exit path (clean end, stop request, error). None of the calls between them may
//! allocate, log, lock or block beyond the bus exchange itself: they run on the real-time
//! thread (`tests/tests/no_alloc_stack.rs` counts it for the simulation).
//!
//! Times are `u64` ns of `CLOCK_MONOTONIC` in realtime mode and virtual (`k period_ns`) in
//! lockstep mode; a real drive runs in realtime mode only.

use nalgebra::Vector3;

use crate::config::StackConfig;
use crate::plant::{Plant, PlantError};

/// What the hardware measured at one sampling instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Joint angles, rad (as the encoders report them: quantised, noisy).
    pub q_rad: Vector3<f64>,
    /// The torque in effect at the sampling instant, after the actuators' own limits, N m.
    pub tau_applied_nm: Vector3<f64>,
    /// The instant the encoders were read at, ns: the sampling instant asked for, unless the
    /// hardware could only read later (a drive latches its inputs at a DC event, SYNC1 here: a
    /// frame that came back late carries those of a later one). The realtime loop publishes
    /// the reading as the sample of the period it belongs to ([`crate::realtime`]).
    pub t_valid_ns: u64,
}

/// The hardware's fixed limits, read once before the first period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest |torque| each actuator applies; more is saturated to it, N m.
    pub tau_max_nm: [f64; 3],
    /// Lower and upper joint stops, rad.
    pub q_min_rad: f64,
    /// Upper joint stop, rad.
    pub q_max_rad: f64,
}

/// The hardware's state after a period.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Status {
    /// A fault of the hardware itself (0: none; otherwise the driver's own code, e.g. a
    /// drive's error register). Every later sample carries `SENSOR_FLAG_HARDWARE_FAULT`.
    pub fault_code: u32,
    /// An actuator saturated at its limit during the last period.
    pub saturated: bool,
}

/// The actuators and encoders of the robot, driven by the plant process's loops.
///
/// See the module docs for the order of the calls. `Error` is returned by the loops as
/// `PlantSimError` (so `PlantSimError: From<Self::Error>` is required by them).
pub trait Hardware {
    /// Why the hardware cannot go on (ends the run with exit 1).
    type Error: core::error::Error + Send + Sync + 'static;

    /// The fixed limits of the actuators and joints.
    fn limits(&self) -> Limits;

    /// Powers the actuators at `t_ns`, with zero torque until the first [`Hardware::write`].
    fn enable(&mut self, t_ns: u64) -> Result<(), Self::Error>;

    /// The sample valid at the sampling instant `t_sample_ns` (the loop calls it at that
    /// instant). `None`: the hardware has no reading for this period (a drive's frame lost or
    /// back after its deadline): a missed cycle, for which the loop publishes no sample; the
    /// torque held stays in effect. A hardware that cannot go on returns an error, or a
    /// reading with its [`Status::fault_code`] set.
    fn read(&mut self, t_sample_ns: u64) -> Result<Option<Reading>, Self::Error>;

    /// Holds `tau_nm` from `t_ns` on (the previous torque was in effect until then).
    fn write(&mut self, tau_nm: &Vector3<f64>, t_ns: u64) -> Result<(), Self::Error>;

    /// The period ends at `t_end_ns`, the next sampling instant. Also called, one period at a
    /// time, for the periods a stalled loop lost (the torque held meanwhile stays in effect).
    fn end_period(&mut self, t_end_ns: u64) -> Result<(), Self::Error>;

    /// The plant's watchdog tripped at `t_ns`: torque off for the rest of the run. The
    /// default holds zero torque; a drive also brakes by itself (CiA 402 quick stop).
    fn torque_off(&mut self, t_ns: u64) -> Result<(), Self::Error> {
        self.write(&Vector3::zeros(), t_ns)
    }

    /// Faults and saturation of the last period.
    /// The run's task started at cycle `k_task` (the gate forwards the controller's
    /// announcement): scenario events of a simulation count from it. Real hardware ignores it
    /// (the default).
    fn task_started(&mut self, _k_task: u64) {}

    fn status(&self) -> Status;

    /// Torque off and the actuators disabled. Called once, on every exit path.
    fn disable(&mut self);
}

/// The simulated Delta robot as [`Hardware`]: `Plant` integrated piecewise between the
/// arrivals of the torques (zero-order hold with the real transport delay).
#[derive(Debug)]
pub struct SimHardware {
    plant: Plant,
    limits: Limits,
    /// The torque held since `t_done_ns`.
    tau_nm: Vector3<f64>,
    /// Plant time integrated so far, ns.
    t_done_ns: u64,
}

impl SimHardware {
    /// The simulated robot of `cfg` (`[plant]`), at rest at the trajectory's start.
    pub fn new(cfg: &StackConfig) -> Result<Self, PlantError> {
        let lim = cfg.plant.actuator_limit_nm;
        Ok(Self {
            plant: Plant::new(cfg)?,
            limits: Limits {
                tau_max_nm: [lim; 3],
                q_min_rad: cfg.plant.q_min_rad,
                q_max_rad: cfg.plant.q_max_rad,
            },
            tau_nm: Vector3::zeros(),
            t_done_ns: 0,
        })
    }

    /// The simulated robot (for tests and reports).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Integrates the held torque from `t_done_ns` to `t_ns` (nothing if not later).
    fn advance_to(&mut self, t_ns: u64) -> Result<(), PlantError> {
        if t_ns > self.t_done_ns {
            self.plant
                .advance(&self.tau_nm, (t_ns - self.t_done_ns) as f64 * 1e-9)?;
            self.t_done_ns = t_ns;
        }
        Ok(())
    }
}

impl Hardware for SimHardware {
    type Error = PlantError;

    fn limits(&self) -> Limits {
        self.limits
    }

    fn enable(&mut self, t_ns: u64) -> Result<(), PlantError> {
        self.tau_nm = Vector3::zeros();
        self.t_done_ns = t_ns;
        Ok(())
    }

    fn read(&mut self, t_sample_ns: u64) -> Result<Option<Reading>, PlantError> {
        // The plant's state is at the start of the period (`end_period` integrated up to it);
        // `measure` is pure and carries the noise drawn for this cycle. Always a reading.
        Ok(Some(Reading {
            q_rad: self.plant.measure(),
            tau_applied_nm: self.plant.applied_torque_nm(),
            t_valid_ns: t_sample_ns,
        }))
    }

    fn write(&mut self, tau_nm: &Vector3<f64>, t_ns: u64) -> Result<(), PlantError> {
        self.advance_to(t_ns)?;
        self.tau_nm = *tau_nm;
        Ok(())
    }

    fn end_period(&mut self, t_end_ns: u64) -> Result<(), PlantError> {
        // A whole period in one call integrates `period_ns as f64 * 1e-9`, bit for bit the
        // step `Plant::step` takes (`StackConfig::period_s`): lockstep runs are unchanged.
        self.advance_to(t_end_ns)?;
        self.plant.end_period();
        Ok(())
    }

    fn task_started(&mut self, k_task: u64) {
        self.plant.set_task_start(k_task);
    }

    fn status(&self) -> Status {
        Status {
            fault_code: 0,
            saturated: self.plant.saturated(),
        }
    }

    fn disable(&mut self) {
        self.tau_nm = Vector3::zeros();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_a_period_is_one_write_and_one_end_expect_bit_identical_to_plant_step() {
        let cfg = StackConfig::default();
        let mut reference = Plant::new(&cfg).unwrap();
        let mut sut = SimHardware::new(&cfg).unwrap();
        let period_ns = cfg.run.period_ns;
        sut.enable(0).unwrap();
        for k in 0..50u64 {
            let tau = Vector3::new(0.5, -0.2, 0.1 * k as f64);
            assert_eq!(
                sut.read(k * period_ns).unwrap().expect("a reading").q_rad,
                reference.measure()
            );
            sut.write(&tau, k * period_ns).unwrap();
            sut.end_period((k + 1) * period_ns).unwrap();
            reference.step(&tau).unwrap();
        }
        assert_eq!(sut.plant().q_rad(), reference.q_rad());
        assert_eq!(sut.plant().qd_radps(), reference.qd_radps());
    }

    #[test]
    fn when_torque_arrives_mid_period_expect_old_torque_held_until_then() {
        let cfg = StackConfig::default();
        let mut reference = Plant::new(&cfg).unwrap();
        let mut sut = SimHardware::new(&cfg).unwrap();
        let (old, new) = (Vector3::new(1.0, 1.0, 1.0), Vector3::new(-2.0, 0.0, 2.0));
        sut.enable(0).unwrap();
        sut.write(&old, 0).unwrap();
        sut.write(&new, 300_000).unwrap();
        sut.end_period(1_000_000).unwrap();
        reference.advance(&old, 300_000.0 * 1e-9).unwrap();
        reference.advance(&new, 700_000.0 * 1e-9).unwrap();
        reference.end_period();
        assert_eq!(sut.plant().q_rad(), reference.q_rad());
        assert_eq!(
            sut.read(1_000_000)
                .unwrap()
                .expect("a reading")
                .tau_applied_nm,
            new
        );
    }

    #[test]
    fn when_the_torque_saturates_expect_status_says_so() {
        let cfg = StackConfig::default();
        let mut sut = SimHardware::new(&cfg).unwrap();
        let over = sut.limits().tau_max_nm[0] * 2.0;
        sut.enable(0).unwrap();
        sut.write(&Vector3::new(over, 0.0, 0.0), 0).unwrap();
        sut.end_period(cfg.run.period_ns).unwrap();
        assert!(sut.status().saturated);
        assert_eq!(sut.status().fault_code, 0);
    }
}
