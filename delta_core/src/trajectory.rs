//! The reference trajectory: a repetitive semi-elliptic pick-and-place motion (MODEL.md, "The
//! reference trajectory"; the paper's Fig. 4 shows the shape but gives no numbers).
//!
//! - Path: the upper half of an ellipse in the x-z plane, centred at `(0, 0, z_home)`, with
//!   semi-axes `a` (x) and `b` (z): `X(phi) = (a cos phi, 0, z_home + b sin phi)`,
//!   `phi in [0, pi]`. A is `phi = pi` (x = -a), B is `phi = 0` (x = +a).
//! - Time law: each half cycle goes rest to rest along `phi` with the quintic
//!   `s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`, `tau = t / T`: from A over the top to B
//!   (`phi = pi (1 - s)`), then back (`phi = pi s`), repeated forever.
//! - `T` is chosen so that the peak Cartesian acceleration `max |Xddot|` along the path is
//!   `n g`. Accelerations scale as `1 / T^2`, so `a_peak(1 s)` is found once by dense sampling
//!   and `T = sqrt(a_peak(1 s) / (n g))`.
//! - Joint references: `qd = IK(Xd)`, `qd_dot = J^-1 Xd_dot`,
//!   `qd_ddot = J^-1 (Xd_ddot - Jdot qd_dot)`.
//!
//! Every evaluation is a pure function of `t`; nothing allocates after construction.

use std::f64::consts::PI;

use nalgebra::Vector3;
use thiserror::Error;

use crate::config::{ScenarioKind, TrajectoryConfig};
use crate::kinematics::{DeltaKinematics, KinematicsError};
use crate::params::{GRAVITY_MPS2, RobotParams};

/// Number of samples of `tau in [0, 1]` used to find the peak acceleration at `T = 1 s`.
const PEAK_SEARCH_SAMPLES: usize = 20_001;

/// Why a trajectory cannot be built or evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum TrajectoryError {
    /// A configuration value is not finite or not positive.
    #[error("invalid trajectory parameter: {0}")]
    InvalidParameter(&'static str),
    /// The requested time is negative or not finite.
    #[error("trajectory time must be finite and >= 0")]
    InvalidTime,
    /// The path leaves the workspace, or passes a singular configuration.
    #[error("the reference path is not feasible: {0}")]
    Kinematics(#[from] KinematicsError),
}

/// The Cartesian reference at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianRef {
    /// Position of the plate, m.
    pub x_m: Vector3<f64>,
    /// Velocity, m/s.
    pub xd_mps: Vector3<f64>,
    /// Acceleration, m/s^2.
    pub xdd_mps2: Vector3<f64>,
}

/// The joint-space reference at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointRef {
    /// `qd`, rad.
    pub q_rad: Vector3<f64>,
    /// `qd_dot`, rad/s.
    pub qd_radps: Vector3<f64>,
    /// `qd_ddot`, rad/s^2.
    pub qdd_radps2: Vector3<f64>,
    /// The Cartesian position `Xd` it was computed from, m.
    pub x_m: Vector3<f64>,
}

/// The pick-and-place reference of one scenario.
#[derive(Debug, Clone)]
pub struct Trajectory {
    kin: DeltaKinematics,
    semi_axis_x_m: f64,
    semi_axis_z_m: f64,
    z_home_m: f64,
    half_period_s: f64,
    peak_accel_mps2: f64,
    start_q_rad: Vector3<f64>,
}

/// The quintic rest-to-rest law and its first two derivatives with respect to `tau`.
pub(crate) fn quintic(tau: f64) -> (f64, f64, f64) {
    let t2 = tau * tau;
    let t3 = t2 * tau;
    let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
    let ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2);
    let dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2);
    (s, ds, dds)
}

/// Position, velocity and acceleration of the ellipse point for the arc angle `phi` and its
/// derivatives.
fn ellipse_point(a: f64, b: f64, z0: f64, phi: f64, dphi: f64, ddphi: f64) -> CartesianRef {
    let (sp, cp) = phi.sin_cos();
    CartesianRef {
        x_m: Vector3::new(a * cp, 0.0, z0 + b * sp),
        xd_mps: Vector3::new(-a * sp * dphi, 0.0, b * cp * dphi),
        xdd_mps2: Vector3::new(
            -a * (cp * dphi * dphi + sp * ddphi),
            0.0,
            b * (-sp * dphi * dphi + cp * ddphi),
        ),
    }
}

impl Trajectory {
    /// Builds the reference of `scenario` for the robot `robot` (its `z_home_m` is the centre
    /// of the ellipse) (nominal and payload-step use
    /// `nominal_peak_accel_g`, high-speed uses `high_speed_peak_accel_g`), and checks that the
    /// start point is reachable.
    pub fn new(
        cfg: &TrajectoryConfig,
        scenario: ScenarioKind,
        robot: &RobotParams,
    ) -> Result<Self, TrajectoryError> {
        let kin = DeltaKinematics::new(robot);
        let peak_g = match scenario {
            ScenarioKind::Nominal
            | ScenarioKind::PayloadStep
            | ScenarioKind::Hold
            | ScenarioKind::PickPlace => cfg.nominal_peak_accel_g,
            ScenarioKind::HighSpeed => cfg.high_speed_peak_accel_g,
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(cfg.semi_axis_x_m) {
            return Err(TrajectoryError::InvalidParameter("semi_axis_x_m"));
        }
        if !positive(cfg.semi_axis_z_m) {
            return Err(TrajectoryError::InvalidParameter("semi_axis_z_m"));
        }
        if !positive(peak_g) {
            return Err(TrajectoryError::InvalidParameter("peak acceleration"));
        }
        let z_home_m = robot.z_home_m;
        let (a, b) = (cfg.semi_axis_x_m, cfg.semi_axis_z_m);
        let peak_1s = Self::peak_accel_for_unit_period(a, b);
        let peak_accel_mps2 = peak_g * GRAVITY_MPS2;
        let half_period_s = (peak_1s / peak_accel_mps2).sqrt();
        if !positive(half_period_s) {
            return Err(TrajectoryError::InvalidParameter("half period"));
        }
        let start_x = Vector3::new(-a, 0.0, z_home_m);
        let start_q_rad = kin.inverse(&start_x)?;
        let sut = Self {
            kin,
            semi_axis_x_m: a,
            semi_axis_z_m: b,
            z_home_m,
            half_period_s,
            peak_accel_mps2,
            start_q_rad,
        };
        // The whole path must be feasible: check it densely once, here, not in the loop.
        let n = 400;
        for i in 0..=n {
            let t = 2.0 * half_period_s * i as f64 / n as f64;
            sut.joint(t)?;
        }
        Ok(sut)
    }

    /// Peak `|Xddot|` of one half cycle for `T = 1 s`, by dense sampling of `tau`, m/s^2.
    fn peak_accel_for_unit_period(a: f64, b: f64) -> f64 {
        let mut peak: f64 = 0.0;
        for i in 0..PEAK_SEARCH_SAMPLES {
            let tau = i as f64 / (PEAK_SEARCH_SAMPLES - 1) as f64;
            let (s, ds, dds) = quintic(tau);
            let c = ellipse_point(a, b, 0.0, PI * (1.0 - s), -PI * ds, -PI * dds);
            peak = peak.max(c.xdd_mps2.norm());
        }
        peak
    }

    /// Duration `T` of one half cycle (A to B or B to A), s.
    pub fn half_period_s(&self) -> f64 {
        self.half_period_s
    }

    /// The peak Cartesian acceleration along the path, m/s^2 (`n g`).
    pub fn peak_accel_mps2(&self) -> f64 {
        self.peak_accel_mps2
    }

    /// Joint angles at the start point A (the plant starts there at rest), rad.
    pub fn start_q_rad(&self) -> Vector3<f64> {
        self.start_q_rad
    }

    /// The Cartesian reference at `t_s >= 0` (negative or non-finite times give the start
    /// point at rest; [`Trajectory::joint`] rejects them).
    pub fn cartesian(&self, t_s: f64) -> CartesianRef {
        let (a, b, z0) = (self.semi_axis_x_m, self.semi_axis_z_m, self.z_home_m);
        if !(t_s.is_finite() && t_s > 0.0) {
            return ellipse_point(a, b, z0, PI, 0.0, 0.0);
        }
        let t_half = self.half_period_s;
        let cycles = (t_s / t_half).floor();
        let tau = ((t_s - cycles * t_half) / t_half).clamp(0.0, 1.0);
        let (s, ds, dds) = quintic(tau);
        let (dphi_dtau, ddphi_dtau) = (PI * ds / t_half, PI * dds / (t_half * t_half));
        // Even half cycles go from A (phi = pi) to B (phi = 0), odd ones back.
        if (cycles as u64).is_multiple_of(2) {
            ellipse_point(a, b, z0, PI * (1.0 - s), -dphi_dtau, -ddphi_dtau)
        } else {
            ellipse_point(a, b, z0, PI * s, dphi_dtau, ddphi_dtau)
        }
    }

    /// The joint reference at `t_s`: `qd = IK(Xd)`, `qd_dot = J^-1 Xd_dot`,
    /// `qd_ddot = J^-1 (Xd_ddot - Jdot qd_dot)`.
    pub fn joint(&self, t_s: f64) -> Result<JointRef, TrajectoryError> {
        if !(t_s.is_finite() && t_s >= 0.0) {
            return Err(TrajectoryError::InvalidTime);
        }
        let c = self.cartesian(t_s);
        let q = self.kin.inverse(&c.x_m)?;
        let j = self.kin.jacobian(&q, &c.x_m)?;
        let lu = j.lu();
        let qd = lu.solve(&c.xd_mps).ok_or(KinematicsError::Singular)?;
        let jdot = self.kin.jacobian_dot(&q, &qd, &c.x_m, &c.xd_mps)?;
        let qdd = lu
            .solve(&(c.xdd_mps2 - jdot * qd))
            .ok_or(KinematicsError::Singular)?;
        if !(qd.iter().all(|v| v.is_finite()) && qdd.iter().all(|v| v.is_finite())) {
            return Err(KinematicsError::NonFinite.into());
        }
        Ok(JointRef {
            q_rad: q,
            qd_radps: qd,
            qdd_radps2: qdd,
            x_m: c.x_m,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::RobotParams;

    fn sut(scenario: ScenarioKind) -> Trajectory {
        Trajectory::new(
            &TrajectoryConfig::default(),
            scenario,
            &RobotParams::paper(),
        )
        .unwrap()
    }

    #[test]
    fn when_sampled_densely_expect_peak_acceleration_equal_to_n_g() {
        for (scenario, g) in [
            (ScenarioKind::Nominal, 2.5),
            (ScenarioKind::HighSpeed, 10.0),
        ] {
            let sut = sut(scenario);
            let t_half = sut.half_period_s();
            let mut peak: f64 = 0.0;
            for i in 0..=100_000 {
                let t = 2.0 * t_half * i as f64 / 100_000.0;
                peak = peak.max(sut.cartesian(t).xdd_mps2.norm());
            }
            let want = g * GRAVITY_MPS2;
            assert!((peak - want).abs() < 1e-3 * want, "{peak} vs {want}");
        }
    }

    #[test]
    fn when_half_cycle_ends_expect_rest_at_the_other_end() {
        let sut = sut(ScenarioKind::Nominal);
        let t = sut.half_period_s();
        let at_a = sut.cartesian(0.0);
        let at_b = sut.cartesian(t);
        let back_at_a = sut.cartesian(2.0 * t);
        assert!((at_a.x_m.x + 0.10).abs() < 1e-12);
        assert!((at_b.x_m.x - 0.10).abs() < 1e-9);
        assert!((back_at_a.x_m.x + 0.10).abs() < 1e-9);
        for c in [at_a, at_b, back_at_a] {
            assert!(c.xd_mps.norm() < 1e-9 && c.xdd_mps2.norm() < 1e-6);
        }
    }

    #[test]
    fn when_halfway_expect_top_of_the_ellipse() {
        let sut = sut(ScenarioKind::Nominal);
        let c = sut.cartesian(0.5 * sut.half_period_s());
        assert!(c.x_m.x.abs() < 1e-12);
        assert!((c.x_m.z - (-0.42 + 0.05)).abs() < 1e-12);
    }

    #[test]
    fn when_differentiated_numerically_expect_the_analytic_derivatives() {
        let sut = sut(ScenarioKind::HighSpeed);
        let h = 1e-6;
        for i in 1..40 {
            let t = 0.013 * i as f64;
            let (c0, c1, cm) = (sut.cartesian(t), sut.cartesian(t + h), sut.cartesian(t - h));
            let v = (c1.x_m - cm.x_m) / (2.0 * h);
            let a = (c1.xd_mps - cm.xd_mps) / (2.0 * h);
            assert!((v - c0.xd_mps).norm() < 1e-5, "t = {t}");
            assert!((a - c0.xdd_mps2).norm() < 1e-3, "t = {t}");
            let j0 = sut.joint(t).unwrap();
            let (j1, jm) = (sut.joint(t + h).unwrap(), sut.joint(t - h).unwrap());
            let qd = (j1.q_rad - jm.q_rad) / (2.0 * h);
            let qdd = (j1.qd_radps - jm.qd_radps) / (2.0 * h);
            assert!((qd - j0.qd_radps).norm() < 1e-4, "t = {t}");
            assert!((qdd - j0.qdd_radps2).norm() < 1e-2 * (1.0 + j0.qdd_radps2.norm()));
        }
    }

    #[test]
    fn when_time_is_negative_expect_error() {
        assert_eq!(
            sut(ScenarioKind::Nominal).joint(-1.0),
            Err(TrajectoryError::InvalidTime)
        );
    }

    #[test]
    fn when_ellipse_is_out_of_reach_expect_error() {
        let cfg = TrajectoryConfig {
            semi_axis_x_m: 2.0,
            ..TrajectoryConfig::default()
        };
        assert!(matches!(
            Trajectory::new(&cfg, ScenarioKind::Nominal, &RobotParams::paper()),
            Err(TrajectoryError::Kinematics(_))
        ));
    }

    #[test]
    fn when_high_speed_expect_half_period_halved() {
        let (n, h) = (sut(ScenarioKind::Nominal), sut(ScenarioKind::HighSpeed));
        assert!((n.half_period_s() / h.half_period_s() - 2.0).abs() < 1e-12);
    }
}
