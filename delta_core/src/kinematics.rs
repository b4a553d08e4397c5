//! Delta kinematics: IK, FK, Jacobian and its time derivative. Allocation-free, fixed-size.
//!
//! Conventions (MODEL.md): the elbow of arm i is at `(R + L cos q_i) u_i + L sin q_i e_z`,
//! the forearm joint on the plate at `X + r u_i`; only `rho = R - r` matters. Constraint per
//! arm: `|X - rho u_i - L (cos q_i u_i + sin q_i e_z)|^2 = l^2`.
//!
//! Writing `c_i(q_i) = rho u_i + L (cos q_i u_i + sin q_i e_z)` (the elbow, shifted by the plate
//! radius) and `d_i = X - c_i(q_i)` (the forearm vector), the constraint is
//! `Phi_i(X, q) = (|d_i|^2 - l^2) / 2 = 0`. Its differential gives the velocity model used by
//! the paper's eq. 21-23:
//!
//! - `A = dPhi/dX`, row i = `d_i^T`;
//! - `B = dPhi/dq = diag(b_i)`, `b_i = -d_i . c_i'(q_i)`, `c_i' = L (-sin q_i u_i + cos q_i e_z)`;
//! - `A Xdot + B qdot = 0`, so `Xdot = J qdot` with `J = -A^-1 B`, and `J^-1 = -B^-1 A`;
//! - differentiating `A J + B = 0` once more: `Jdot = -A^-1 (Adot J + Bdot)`, with
//!   row i of `Adot` = `(Xdot - c_i' qdot_i)^T` and
//!   `bdot_i = -((Xdot - c_i' qdot_i) . c_i' + d_i . c_i'' qdot_i)`,
//!   `c_i'' = -L (cos q_i u_i + sin q_i e_z)`.
//!
//! `A` is singular where the three forearms are coplanar (a parallel singularity, e.g. the
//! plate in the plane of the elbows); `B` is singular where a forearm is aligned with its rear
//! arm in the arm's plane (the border of the workspace). Both are reported as
//! [`KinematicsError::Singular`], never as NaN or infinite values.

use std::cmp::Ordering;

use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

use crate::params::RobotParams;

/// Why a kinematic quantity does not exist at the requested point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum KinematicsError {
    /// The Cartesian point is outside the reachable workspace (IK has no real solution).
    #[error("the point is out of reach of arm {arm}")]
    Unreachable {
        /// 0-based index of the arm that cannot reach.
        arm: usize,
    },
    /// The configuration is singular: FK's sphere centres are collinear or the three spheres
    /// do not meet (the joint angles cannot be assembled), or `J` (its `A` or `B` factor) is
    /// not invertible, or the mass matrix is not positive definite.
    #[error("singular configuration")]
    Singular,
    /// IK: every arm reaches the point, but only with the plate on or above the plane of the
    /// elbows (the robot's other assembly mode), which FK never returns.
    #[error("the point is not below the elbows (the other assembly mode of the robot)")]
    NotBelowElbows,
    /// The input contains NaN or an infinity (or a result would overflow to one).
    #[error("non-finite input")]
    NonFinite,
}

/// Relative threshold below which `sin^2` of the angle between two sides of the triangle of
/// sphere centres counts as collinear (FK).
const COLLINEAR_SIN2_TOL: f64 = 1e-18;
/// Relative threshold on `|det A| / (|d_1| |d_2| |d_3|)` and on `|b_i| / (|d_i| L)` below which
/// `A` or `B` counts as singular.
const SINGULAR_TOL: f64 = 1e-9;
/// IK: the least height of the plate below the plane of the elbows (sphere centres), m. Closer
/// than this the configuration is at a parallel singularity and FK's square root loses its
/// accuracy; such points are reported as [`KinematicsError::NotBelowElbows`].
const BELOW_ELBOWS_MIN_M: f64 = 1e-6;

/// Position, velocity and first-order kinematics of the plate for one joint state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicState {
    /// Plate centre `X`, m (FK).
    pub x_m: Vector3<f64>,
    /// Plate velocity `Xdot = J qdot`, m/s.
    pub xd_mps: Vector3<f64>,
    /// Jacobian `J` (row i = `dX_i/dq`), m/rad.
    pub j: Matrix3<f64>,
    /// Time derivative of the Jacobian along the motion, m/(rad s).
    pub jdot: Matrix3<f64>,
}

/// The Delta robot's geometry, ready for kinematics. Cheap to copy; every method is
/// allocation-free and returns an error rather than a non-finite value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeltaKinematics {
    /// `L`, rear-arm length, m.
    rear_arm_length_m: f64,
    /// `l`, forearm length, m.
    forearm_length_m: f64,
    /// `R`, base radius, m.
    base_radius_m: f64,
    /// `r`, plate radius, m.
    plate_radius_m: f64,
    /// `rho = R - r`, m.
    rho_m: f64,
    /// `u_i`, horizontal unit vector of each arm's plane.
    u: [Vector3<f64>; 3],
}

/// `A`, `b` (the diagonal of `B`) and the per-arm vectors they were built from.
#[derive(Debug, Clone, Copy)]
struct Constraint {
    /// `A^-1`.
    a_inv: Matrix3<f64>,
    /// Diagonal of `B`.
    b: Vector3<f64>,
    /// `d_i = X - c_i`, forearm vectors.
    d: [Vector3<f64>; 3],
    /// `c_i'(q_i)`.
    dc: [Vector3<f64>; 3],
    /// `c_i''(q_i)`.
    ddc: [Vector3<f64>; 3],
}

/// `x > y`; false if either is NaN (so `!greater` also catches NaN).
fn greater(x: f64, y: f64) -> bool {
    x.partial_cmp(&y) == Some(Ordering::Greater)
}

/// `x >= y`; false if either is NaN.
fn greater_or_equal(x: f64, y: f64) -> bool {
    matches!(x.partial_cmp(&y), Some(Ordering::Greater | Ordering::Equal))
}

fn all_finite_v(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn all_finite_m(m: &Matrix3<f64>) -> bool {
    m.iter().all(|x| x.is_finite())
}

fn check_v(v: &Vector3<f64>) -> Result<(), KinematicsError> {
    if all_finite_v(v) {
        Ok(())
    } else {
        Err(KinematicsError::NonFinite)
    }
}

fn finite_v(v: Vector3<f64>) -> Result<Vector3<f64>, KinematicsError> {
    check_v(&v).map(|()| v)
}

fn finite_m(m: Matrix3<f64>) -> Result<Matrix3<f64>, KinematicsError> {
    if all_finite_m(&m) {
        Ok(m)
    } else {
        Err(KinematicsError::NonFinite)
    }
}

impl DeltaKinematics {
    /// Takes the geometry from `params` (`L`, `l`, `R`, `r`, the arm azimuths). The values are
    /// expected to be validated (`RobotParams::validate`); invalid ones give errors later,
    /// never NaN.
    pub fn new(params: &RobotParams) -> Self {
        Self {
            rear_arm_length_m: params.rear_arm_length_m,
            forearm_length_m: params.forearm_length_m,
            base_radius_m: params.base_radius_m,
            plate_radius_m: params.plate_radius_m,
            rho_m: params.rho_m(),
            u: [params.arm_axis(0), params.arm_axis(1), params.arm_axis(2)],
        }
    }

    /// `c_i(q_i) = rho u_i + L (cos q_i u_i + sin q_i e_z)`: the sphere centre of arm `i`.
    fn sphere_centre(&self, i: usize, q_rad: f64) -> Vector3<f64> {
        let (s, c) = q_rad.sin_cos();
        let l = self.rear_arm_length_m;
        self.u[i] * (self.rho_m + l * c) + Vector3::new(0.0, 0.0, l * s)
    }

    /// `c_i'(q_i) = L (-sin q_i u_i + cos q_i e_z)`.
    fn sphere_centre_d(&self, i: usize, q_rad: f64) -> Vector3<f64> {
        let (s, c) = q_rad.sin_cos();
        let l = self.rear_arm_length_m;
        self.u[i] * (-l * s) + Vector3::new(0.0, 0.0, l * c)
    }

    /// `c_i''(q_i) = -L (cos q_i u_i + sin q_i e_z)`.
    fn sphere_centre_dd(&self, i: usize, q_rad: f64) -> Vector3<f64> {
        let (s, c) = q_rad.sin_cos();
        let l = self.rear_arm_length_m;
        self.u[i] * (-l * c) + Vector3::new(0.0, 0.0, -l * s)
    }

    /// Forward kinematics: the plate centre `X` (m) for the joint angles `q` (rad).
    ///
    /// Closed form: `X` is on the three spheres of radius `l` around `c_i(q_i)`, so it lies on
    /// the normal of the triangle `c_1 c_2 c_3` through its circumcentre, at distance
    /// `h = sqrt(l^2 - rc^2)` (rc the circumradius). Of the two points, the one below the
    /// elbows (lower z) is returned.
    ///
    /// Errors: `NonFinite` for a non-finite `q`; `Singular` when the centres are collinear or
    /// the spheres do not meet (no assembly for these angles).
    pub fn forward(&self, q_rad: &Vector3<f64>) -> Result<Vector3<f64>, KinematicsError> {
        check_v(q_rad)?;
        let c0 = self.sphere_centre(0, q_rad[0]);
        let a = self.sphere_centre(1, q_rad[1]) - c0;
        let b = self.sphere_centre(2, q_rad[2]) - c0;
        let n = a.cross(&b);
        let n2 = n.norm_squared();
        let a2 = a.norm_squared();
        let b2 = b.norm_squared();
        if !greater(n2, COLLINEAR_SIN2_TOL * a2 * b2) {
            return Err(KinematicsError::Singular);
        }
        // Circumcentre offset from c_0: (|a|^2 b x n + |b|^2 n x a) / (2 |n|^2).
        let offset = (b.cross(&n) * a2 + n.cross(&a) * b2) / (2.0 * n2);
        let h2 = self.forearm_length_m * self.forearm_length_m - offset.norm_squared();
        if !greater_or_equal(h2, 0.0) {
            return Err(KinematicsError::Singular);
        }
        let mut n_hat = n / n2.sqrt();
        if n_hat.z < 0.0 {
            n_hat = -n_hat;
        }
        finite_v(c0 + offset - n_hat * h2.sqrt())
    }

    /// Inverse kinematics: the joint angles `q` (rad, in (-pi, pi]) that put the plate centre
    /// at `x_m`, elbow-out branch.
    ///
    /// Per arm, with `a = X - rho u_i`, the constraint reads
    /// `(a . u_i) cos q + a_z sin q = (|a|^2 + L^2 - l^2) / (2 L)`, i.e.
    /// `r cos(q - phi) = k` with `r = hypot(a . u_i, a_z)`, `phi = atan2(a_z, a . u_i)`; the
    /// branch taken is `q = phi + acos(k / r)`, the one whose elbow is farther from the vertical
    /// axis whenever the plate is below the actuator axis (the whole useful workspace), and
    /// continuous across it.
    ///
    /// The point must also be below the plane of the elbows (FK's branch), so that
    /// `FK(IK(X)) = X` wherever IK succeeds.
    ///
    /// Errors: `NonFinite` for a non-finite `x_m`; `Unreachable { arm }` for the first arm
    /// that cannot reach the point; `NotBelowElbows` if the arms reach it only with the plate
    /// on or above the elbows' plane; `Singular` if the elbows are then collinear.
    pub fn inverse(&self, x_m: &Vector3<f64>) -> Result<Vector3<f64>, KinematicsError> {
        check_v(x_m)?;
        let l_rear = self.rear_arm_length_m;
        let l_fore = self.forearm_length_m;
        let mut q = Vector3::zeros();
        for (i, u) in self.u.iter().enumerate() {
            let a = x_m - u * self.rho_m;
            let p = a.dot(u);
            let z = a.z;
            let k = (a.norm_squared() + l_rear * l_rear - l_fore * l_fore) / (2.0 * l_rear);
            let r = p.hypot(z);
            if !greater(r, 0.0) || !greater_or_equal(r, k.abs()) {
                return Err(KinematicsError::Unreachable { arm: i });
            }
            let phi = z.atan2(p);
            // acos(k / r), computed as atan2 for accuracy near the borders.
            let delta = ((r - k) * (r + k)).max(0.0).sqrt().atan2(k);
            let mut qi = phi + delta;
            if qi > std::f64::consts::PI {
                qi -= 2.0 * std::f64::consts::PI;
            }
            q[i] = qi;
        }
        // FK's branch: X below the plane of the three sphere centres (normal pointing up).
        let c0 = self.sphere_centre(0, q[0]);
        let n = (self.sphere_centre(1, q[1]) - c0).cross(&(self.sphere_centre(2, q[2]) - c0));
        let n_norm = n.norm();
        if !greater(n_norm, 0.0) {
            return Err(KinematicsError::Singular);
        }
        let n_up = if n.z < 0.0 { -n } else { n };
        if !greater(-(x_m - c0).dot(&n_up) / n_norm, BELOW_ELBOWS_MIN_M) {
            return Err(KinematicsError::NotBelowElbows);
        }
        finite_v(q)
    }

    /// Builds `A^-1`, `B` and the per-arm vectors at `(q, X)`; `Singular` if `A` or `B` is.
    fn constraint(
        &self,
        q_rad: &Vector3<f64>,
        x_m: &Vector3<f64>,
    ) -> Result<Constraint, KinematicsError> {
        check_v(q_rad)?;
        check_v(x_m)?;
        let mut d = [Vector3::zeros(); 3];
        let mut dc = [Vector3::zeros(); 3];
        let mut ddc = [Vector3::zeros(); 3];
        let mut b = Vector3::zeros();
        for i in 0..3 {
            d[i] = x_m - self.sphere_centre(i, q_rad[i]);
            dc[i] = self.sphere_centre_d(i, q_rad[i]);
            ddc[i] = self.sphere_centre_dd(i, q_rad[i]);
            b[i] = -d[i].dot(&dc[i]);
            let scale = d[i].norm() * self.rear_arm_length_m;
            if !greater(b[i].abs(), SINGULAR_TOL * scale) {
                return Err(KinematicsError::Singular);
            }
        }
        let a = Matrix3::from_rows(&[d[0].transpose(), d[1].transpose(), d[2].transpose()]);
        let det = a.determinant();
        let scale = d[0].norm() * d[1].norm() * d[2].norm();
        if !greater(det.abs(), SINGULAR_TOL * scale) {
            return Err(KinematicsError::Singular);
        }
        let a_inv = a.try_inverse().ok_or(KinematicsError::Singular)?;
        if !all_finite_m(&a_inv) {
            return Err(KinematicsError::Singular);
        }
        Ok(Constraint {
            a_inv,
            b,
            d,
            dc,
            ddc,
        })
    }

    /// `J = -A^-1 B` from a built constraint.
    fn jacobian_of(c: &Constraint) -> Matrix3<f64> {
        -(c.a_inv * Matrix3::from_diagonal(&c.b))
    }

    /// `Jdot = -A^-1 (Adot J + Bdot)` from a built constraint, `J`, `qdot` and `Xdot`.
    fn jacobian_dot_of(
        c: &Constraint,
        j: &Matrix3<f64>,
        qd_radps: &Vector3<f64>,
        xd_mps: &Vector3<f64>,
    ) -> Matrix3<f64> {
        let mut a_dot = Matrix3::zeros();
        let mut b_dot = Vector3::zeros();
        for i in 0..3 {
            let dd = xd_mps - c.dc[i] * qd_radps[i];
            a_dot.set_row(i, &dd.transpose());
            b_dot[i] = -(dd.dot(&c.dc[i]) + c.d[i].dot(&c.ddc[i]) * qd_radps[i]);
        }
        -(c.a_inv * (a_dot * j + Matrix3::from_diagonal(&b_dot)))
    }

    /// The Jacobian `J` (m/rad, row i = `dX_i/dq`) at `(q, X)`, `X = FK(q)` given by the
    /// caller: `Xdot = J qdot`, `J = -A^-1 B` (module docs).
    ///
    /// Errors: `NonFinite`; `Singular` if `A` or `B` is singular.
    pub fn jacobian(
        &self,
        q_rad: &Vector3<f64>,
        x_m: &Vector3<f64>,
    ) -> Result<Matrix3<f64>, KinematicsError> {
        let c = self.constraint(q_rad, x_m)?;
        finite_m(Self::jacobian_of(&c))
    }

    /// The inverse Jacobian `J^-1 = -B^-1 A` (rad/m) at `(q, X)`: `qdot = J^-1 Xdot`. Computed
    /// directly (no 3x3 inversion of `J`); same errors as [`Self::jacobian`].
    pub fn inverse_jacobian(
        &self,
        q_rad: &Vector3<f64>,
        x_m: &Vector3<f64>,
    ) -> Result<Matrix3<f64>, KinematicsError> {
        let c = self.constraint(q_rad, x_m)?;
        let mut j_inv = Matrix3::zeros();
        for i in 0..3 {
            j_inv.set_row(i, &(c.d[i] * (-1.0 / c.b[i])).transpose());
        }
        finite_m(j_inv)
    }

    /// The time derivative `Jdot` (m/(rad s)) along the motion `(q, qdot)` with `X = FK(q)` and
    /// `Xdot = J qdot` given by the caller: `Jdot = -A^-1 (Adot J + Bdot)` (module docs).
    ///
    /// Errors: as [`Self::jacobian`], and `NonFinite` for non-finite velocities.
    pub fn jacobian_dot(
        &self,
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
        x_m: &Vector3<f64>,
        xd_mps: &Vector3<f64>,
    ) -> Result<Matrix3<f64>, KinematicsError> {
        check_v(qd_radps)?;
        check_v(xd_mps)?;
        let c = self.constraint(q_rad, x_m)?;
        let j = Self::jacobian_of(&c);
        finite_m(Self::jacobian_dot_of(&c, &j, qd_radps, xd_mps))
    }

    /// FK, plate velocity, `J` and `Jdot` for one joint state, sharing the work.
    pub fn state(
        &self,
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
    ) -> Result<KinematicState, KinematicsError> {
        check_v(qd_radps)?;
        let x_m = self.forward(q_rad)?;
        let c = self.constraint(q_rad, &x_m)?;
        let j = Self::jacobian_of(&c);
        let xd_mps = j * qd_radps;
        let jdot = Self::jacobian_dot_of(&c, &j, qd_radps, &xd_mps);
        Ok(KinematicState {
            x_m,
            xd_mps: finite_v(xd_mps)?,
            j: finite_m(j)?,
            jdot: finite_m(jdot)?,
        })
    }

    /// World positions of the three elbows, `(R + L cos q_i) u_i + L sin q_i e_z`, m (for the
    /// 3D scene). Non-finite angles give non-finite positions; check `q` first if it may be.
    pub fn elbow_positions(&self, q_rad: &Vector3<f64>) -> [Vector3<f64>; 3] {
        let mut out = [Vector3::zeros(); 3];
        for (i, p) in out.iter_mut().enumerate() {
            let (s, c) = q_rad[i].sin_cos();
            *p = self.u[i] * (self.base_radius_m + self.rear_arm_length_m * c)
                + Vector3::new(0.0, 0.0, self.rear_arm_length_m * s);
        }
        out
    }

    /// World positions of the three actuator axes (rear-arm roots), `R u_i`, m.
    pub fn base_joint_positions(&self) -> [Vector3<f64>; 3] {
        [
            self.u[0] * self.base_radius_m,
            self.u[1] * self.base_radius_m,
            self.u[2] * self.base_radius_m,
        ]
    }

    /// World positions of the three forearm joints on the plate, `X + r u_i`, m.
    pub fn plate_joint_positions(&self, x_m: &Vector3<f64>) -> [Vector3<f64>; 3] {
        [
            x_m + self.u[0] * self.plate_radius_m,
            x_m + self.u[1] * self.plate_radius_m,
            x_m + self.u[2] * self.plate_radius_m,
        ]
    }

    /// `L`, rear-arm length, m.
    pub fn rear_arm_length_m(&self) -> f64 {
        self.rear_arm_length_m
    }

    /// `l`, forearm length, m.
    pub fn forearm_length_m(&self) -> f64 {
        self.forearm_length_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sut() -> DeltaKinematics {
        DeltaKinematics::new(&RobotParams::paper())
    }

    #[test]
    fn when_plate_at_home_expect_symmetric_joint_angles() {
        let p = RobotParams::paper();
        let q = sut().inverse(&Vector3::new(0.0, 0.0, p.z_home_m)).unwrap();
        assert!(
            (q[0] - q[1]).abs() < 1e-14 && (q[0] - q[2]).abs() < 1e-14,
            "{q}"
        );
        // Elbow out and below the base: a small negative angle for this geometry.
        assert!(q[0] < 0.0 && q[0] > -0.6, "{q}");
    }

    #[test]
    fn when_fk_of_ik_at_home_expect_same_point() {
        let x = Vector3::new(0.03, -0.02, -0.40);
        let q = sut().inverse(&x).unwrap();
        let x2 = sut().forward(&q).unwrap();
        assert!((x - x2).norm() < 1e-13, "{x} vs {x2}");
    }

    #[test]
    fn when_elbow_out_expect_elbow_farther_than_other_branch() {
        let s = sut();
        let x = Vector3::new(0.05, 0.02, -0.38);
        let q = s.inverse(&x).unwrap();
        let elbows = s.elbow_positions(&q);
        let r = 0.125;
        for (i, e) in elbows.iter().enumerate() {
            // Radial distance of the elbow exceeds R: the rear arm points outward.
            let radial = (e.x * e.x + e.y * e.y).sqrt();
            assert!(radial > r, "arm {i}: {radial}");
        }
    }

    #[test]
    fn when_point_out_of_reach_expect_unreachable() {
        let s = sut();
        assert!(matches!(
            s.inverse(&Vector3::new(0.0, 0.0, -2.0)),
            Err(KinematicsError::Unreachable { .. })
        ));
        // Far along -y, in arm 0's plane: arm 0 reaches it, arm 1 (the first to fail) does not.
        assert_eq!(
            s.inverse(&Vector3::new(0.0, -0.65, -0.3)),
            Err(KinematicsError::Unreachable { arm: 1 })
        );
    }

    #[test]
    fn when_point_above_the_elbows_expect_not_below_elbows() {
        // Each arm reaches (0, 0, 0.3) m, but only in the other assembly mode.
        assert_eq!(
            sut().inverse(&Vector3::new(0.0, 0.0, 0.3)),
            Err(KinematicsError::NotBelowElbows)
        );
    }

    #[test]
    fn when_input_is_nan_expect_non_finite() {
        let s = sut();
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        let inf = Vector3::new(0.0, f64::INFINITY, 0.0);
        let q = s.inverse(&Vector3::new(0.0, 0.0, -0.42)).unwrap();
        let x = s.forward(&q).unwrap();
        assert_eq!(s.forward(&nan), Err(KinematicsError::NonFinite));
        assert_eq!(s.inverse(&inf), Err(KinematicsError::NonFinite));
        assert_eq!(s.jacobian(&nan, &x), Err(KinematicsError::NonFinite));
        assert_eq!(s.jacobian(&q, &inf), Err(KinematicsError::NonFinite));
        assert_eq!(
            s.jacobian_dot(&q, &nan, &x, &Vector3::zeros()),
            Err(KinematicsError::NonFinite)
        );
        assert_eq!(s.state(&q, &inf), Err(KinematicsError::NonFinite));
    }

    #[test]
    fn when_sphere_centres_collinear_expect_singular_fk() {
        // Arms at -90 and +90 degrees and one on the line between: collinear centres.
        let mut p = RobotParams::paper();
        p.arm_azimuth_rad = [
            (-90.0f64).to_radians(),
            90.0f64.to_radians(),
            90.0f64.to_radians(),
        ];
        let s = DeltaKinematics::new(&p);
        assert_eq!(
            s.forward(&Vector3::new(0.0, 0.0, 0.0)),
            Err(KinematicsError::Singular)
        );
    }

    #[test]
    fn when_spheres_do_not_meet_expect_singular_fk() {
        // All arms straight out and up: the elbows are farther apart than two forearms.
        let mut p = RobotParams::paper();
        p.forearm_length_m = 0.1;
        let s = DeltaKinematics::new(&p);
        assert_eq!(
            s.forward(&Vector3::new(0.0, 0.0, 0.0)),
            Err(KinematicsError::Singular)
        );
    }

    #[test]
    fn when_forearm_aligned_with_rear_arm_expect_singular_jacobian() {
        let s = sut();
        // Arm 0 straight down (q = -pi/2) and its forearm continuing straight down: X lies
        // on the extension of rear arm 0 in its plane, b_0 = 0.
        let q0 = -std::f64::consts::FRAC_PI_2;
        let x = Vector3::new(0.0, -0.1, -0.24 - 0.48);
        let q = Vector3::new(q0, -0.5, -0.5);
        assert_eq!(s.jacobian(&q, &x), Err(KinematicsError::Singular));
        assert_eq!(s.inverse_jacobian(&q, &x), Err(KinematicsError::Singular));
    }

    #[test]
    fn when_jacobian_and_inverse_jacobian_multiplied_expect_identity() {
        let s = sut();
        let x = Vector3::new(0.04, 0.01, -0.39);
        let q = s.inverse(&x).unwrap();
        let j = s.jacobian(&q, &x).unwrap();
        let j_inv = s.inverse_jacobian(&q, &x).unwrap();
        assert!((j * j_inv - Matrix3::identity()).norm() < 1e-12);
    }

    #[test]
    fn when_state_expect_same_as_separate_calls() {
        let s = sut();
        let q = s.inverse(&Vector3::new(-0.05, 0.03, -0.41)).unwrap();
        let qd = Vector3::new(1.0, -2.0, 0.5);
        let st = s.state(&q, &qd).unwrap();
        let x = s.forward(&q).unwrap();
        let j = s.jacobian(&q, &x).unwrap();
        let jd = s.jacobian_dot(&q, &qd, &x, &(j * qd)).unwrap();
        assert_eq!(st.x_m, x);
        assert_eq!(st.j, j);
        assert_eq!(st.jdot, jd);
        assert_eq!(st.xd_mps, j * qd);
    }

    #[test]
    fn when_base_joints_requested_expect_radius_r() {
        for p in sut().base_joint_positions() {
            assert!((p.norm() - 0.125).abs() < 1e-15 && p.z == 0.0);
        }
    }
}
