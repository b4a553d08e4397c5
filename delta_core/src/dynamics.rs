//! Delta dynamics (paper eq. 17-23) and its linear-in-parameters form.
//!
//! `M(q) = I_arm 1 + m_tp J^T J`, `C(q, qdot) qdot = m_tp J^T Jdot qdot`,
//! `G(q) = m_tp g J^T e_z + g m_req cos(q)`; with `Theta = [I_arm, m_tp, m_req]`,
//! `Y(q, qdot, qddot) = [ qddot | J^T (J qddot + Jdot qdot + g e_z) | g cos(q) ]` and
//! `Y Theta = M qddot + C qdot + G` exactly.
//!
//! The model is that of the paper's assumption 4.2: a point mass `m_tp` at the plate centre
//! (plate plus half of each forearm) and three rear arms of inertia `I_arm` and first moment
//! `m_req` about their axes. It is exactly the Euler-Lagrange model of the Lagrangian
//! `1/2 qdot^T M(q) qdot - V(q)` with `V(q) = m_tp g z(q) + g m_req sum_i sin q_i`
//! (q positive upward, potential zero in the base plane), so `G = dV/dq` and the total energy
//! `1/2 qdot^T M qdot + V` is conserved with zero torque.

use nalgebra::{Cholesky, Matrix3, Vector3};

use crate::kinematics::{DeltaKinematics, KinematicState, KinematicsError};
use crate::params::{GRAVITY_MPS2, RobotParams, THETA_I_ARM, THETA_M_REQ, THETA_M_TP};

/// The Delta robot's rigid-body model: kinematics plus the lumped parameters
/// `theta = [I_arm (kg m^2), m_tp (kg), m_req (kg m)]`. Cheap to copy; allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeltaModel {
    /// Geometry.
    pub kin: DeltaKinematics,
    /// `Theta = [I_arm (kg m^2), m_tp (kg), m_req (kg m)]`.
    pub theta: Vector3<f64>,
}

/// `e_z`, the vertical unit vector.
fn e_z() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, 1.0)
}

/// `Cos(q) = [cos q_1, cos q_2, cos q_3]` (paper eq. 19).
fn cos_q(q_rad: &Vector3<f64>) -> Vector3<f64> {
    q_rad.map(f64::cos)
}

fn finite_v(v: Vector3<f64>) -> Result<Vector3<f64>, KinematicsError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        Err(KinematicsError::NonFinite)
    }
}

fn finite_m(m: Matrix3<f64>) -> Result<Matrix3<f64>, KinematicsError> {
    if m.iter().all(|x| x.is_finite()) {
        Ok(m)
    } else {
        Err(KinematicsError::NonFinite)
    }
}

fn finite_s(x: f64) -> Result<f64, KinematicsError> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(KinematicsError::NonFinite)
    }
}

fn check_v(v: &Vector3<f64>) -> Result<(), KinematicsError> {
    finite_v(*v).map(|_| ())
}

impl DeltaModel {
    /// The nominal model of `params` (`theta = params.theta()`).
    pub fn new(params: &RobotParams) -> Self {
        Self::with_theta(params, params.theta())
    }

    /// The geometry of `params` with other lumped parameters (a plant with a payload, an
    /// estimated model).
    pub fn with_theta(params: &RobotParams, theta: Vector3<f64>) -> Self {
        Self {
            kin: DeltaKinematics::new(params),
            theta,
        }
    }

    fn i_arm(&self) -> f64 {
        self.theta[THETA_I_ARM]
    }

    fn m_tp(&self) -> f64 {
        self.theta[THETA_M_TP]
    }

    fn m_req(&self) -> f64 {
        self.theta[THETA_M_REQ]
    }

    /// `M(q) = I_arm 1 + m_tp J^T J` from a Jacobian (paper eq. 23).
    fn mass_of(&self, j: &Matrix3<f64>) -> Matrix3<f64> {
        Matrix3::identity() * self.i_arm() + j.transpose() * j * self.m_tp()
    }

    /// `G(q) = m_tp g J^T e_z + g m_req cos(q)` from a Jacobian (paper eq. 17, 19, 21, 23).
    fn gravity_of(&self, q_rad: &Vector3<f64>, j: &Matrix3<f64>) -> Vector3<f64> {
        j.transpose() * e_z() * (self.m_tp() * GRAVITY_MPS2)
            + cos_q(q_rad) * (GRAVITY_MPS2 * self.m_req())
    }

    /// `X` and `J` at `q` (velocity-free part of the kinematics).
    fn position_jacobian(&self, q_rad: &Vector3<f64>) -> Result<Matrix3<f64>, KinematicsError> {
        let x_m = self.kin.forward(q_rad)?;
        self.kin.jacobian(q_rad, &x_m)
    }

    /// The mass matrix `M(q) = I_arm 1 + m_tp J^T J`, kg m^2 (paper eq. 23).
    pub fn mass_matrix(&self, q_rad: &Vector3<f64>) -> Result<Matrix3<f64>, KinematicsError> {
        let j = self.position_jacobian(q_rad)?;
        finite_m(self.mass_of(&j))
    }

    /// The Coriolis and centrifugal torque `C(q, qdot) qdot = m_tp J^T Jdot qdot`, N m
    /// (paper eq. 23).
    pub fn coriolis_qd(
        &self,
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
    ) -> Result<Vector3<f64>, KinematicsError> {
        let st = self.kin.state(q_rad, qd_radps)?;
        finite_v(st.j.transpose() * (st.jdot * qd_radps) * self.m_tp())
    }

    /// The gravity torque `G(q) = m_tp g J^T e_z + g m_req cos(q)`, N m (paper eq. 23 with
    /// q positive upward); `G = dV/dq` with `V` = [`Self::potential_energy`].
    pub fn gravity(&self, q_rad: &Vector3<f64>) -> Result<Vector3<f64>, KinematicsError> {
        let j = self.position_jacobian(q_rad)?;
        finite_v(self.gravity_of(q_rad, &j))
    }

    /// The regressor from an already computed kinematic state.
    fn regressor_of(
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
        qdd_radps2: &Vector3<f64>,
        st: &KinematicState,
    ) -> Matrix3<f64> {
        let plate =
            st.j.transpose() * (st.j * qdd_radps2 + st.jdot * qd_radps + e_z() * GRAVITY_MPS2);
        Matrix3::from_columns(&[*qdd_radps2, plate, cos_q(q_rad) * GRAVITY_MPS2])
    }

    /// The regressor `Y(q, qdot, qddot) = [ qddot | J^T (J qddot + Jdot qdot + g e_z) |
    /// g cos(q) ]` (columns in the order of `Theta`), so that `Y Theta = M qddot + C qdot + G`
    /// (paper eq. 2 and 14 applied to eq. 23).
    pub fn regressor(
        &self,
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
        qdd_radps2: &Vector3<f64>,
    ) -> Result<Matrix3<f64>, KinematicsError> {
        check_v(qdd_radps2)?;
        let st = self.kin.state(q_rad, qd_radps)?;
        finite_m(Self::regressor_of(q_rad, qd_radps, qdd_radps2, &st))
    }

    /// Inverse dynamics `tau = M qddot + C qdot + G = Y Theta`, N m (paper eq. 23).
    pub fn inverse_dynamics(
        &self,
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
        qdd_radps2: &Vector3<f64>,
    ) -> Result<Vector3<f64>, KinematicsError> {
        let y = self.regressor(q_rad, qd_radps, qdd_radps2)?;
        finite_v(y * self.theta)
    }

    /// Forward dynamics: `qddot = M^-1 (tau - C qdot - G)`, rad/s^2, by a Cholesky
    /// factorisation of the 3x3 `M` (`Singular` if `M` is not positive definite, e.g. for a
    /// non-physical `theta`).
    pub fn forward_dynamics(
        &self,
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
        tau_nm: &Vector3<f64>,
    ) -> Result<Vector3<f64>, KinematicsError> {
        check_v(tau_nm)?;
        let st = self.kin.state(q_rad, qd_radps)?;
        let m = self.mass_of(&st.j);
        let rhs = tau_nm
            - st.j.transpose() * (st.jdot * qd_radps) * self.m_tp()
            - self.gravity_of(q_rad, &st.j);
        let chol = Cholesky::new(m).ok_or(KinematicsError::Singular)?;
        finite_v(chol.solve(&rhs))
    }

    /// Kinetic energy `1/2 qdot^T M(q) qdot`, J.
    pub fn kinetic_energy(
        &self,
        q_rad: &Vector3<f64>,
        qd_radps: &Vector3<f64>,
    ) -> Result<f64, KinematicsError> {
        check_v(qd_radps)?;
        let m = self.mass_matrix(q_rad)?;
        finite_s(0.5 * qd_radps.dot(&(m * qd_radps)))
    }

    /// Potential energy `V(q) = m_tp g z(q) + g m_req sum_i sin q_i`, J, zero in the base
    /// plane; its gradient is [`Self::gravity`].
    pub fn potential_energy(&self, q_rad: &Vector3<f64>) -> Result<f64, KinematicsError> {
        let x_m = self.kin.forward(q_rad)?;
        let arms: f64 = q_rad.iter().map(|q| q.sin()).sum();
        finite_s(GRAVITY_MPS2 * (self.m_tp() * x_m.z + self.m_req() * arms))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn home_q() -> Vector3<f64> {
        let p = RobotParams::paper();
        DeltaKinematics::new(&p)
            .inverse(&Vector3::new(0.0, 0.0, p.z_home_m))
            .unwrap()
    }

    #[test]
    fn when_at_home_expect_symmetric_gravity_and_mass_matrix() {
        let sut = DeltaModel::new(&RobotParams::paper());
        let q = home_q();
        let g = sut.gravity(&q).unwrap();
        assert!(
            (g[0] - g[1]).abs() < 1e-12 && (g[0] - g[2]).abs() < 1e-12,
            "{g}"
        );
        let m = sut.mass_matrix(&q).unwrap();
        assert!((m - m.transpose()).norm() < 1e-15);
        assert!((m[(0, 0)] - m[(1, 1)]).abs() < 1e-12);
    }

    #[test]
    fn when_at_rest_expect_regressor_gives_gravity() {
        let sut = DeltaModel::new(&RobotParams::paper());
        let q = home_q();
        let z = Vector3::zeros();
        let tau = sut.inverse_dynamics(&q, &z, &z).unwrap();
        let g = sut.gravity(&q).unwrap();
        assert!((tau - g).norm() < 1e-14 * g.norm());
    }

    #[test]
    fn when_gravity_torque_applied_expect_no_acceleration() {
        let sut = DeltaModel::new(&RobotParams::paper());
        let q = home_q();
        let z = Vector3::zeros();
        let g = sut.gravity(&q).unwrap();
        let qdd = sut.forward_dynamics(&q, &z, &g).unwrap();
        assert!(qdd.norm() < 1e-12, "{qdd}");
    }

    #[test]
    fn when_released_at_home_expect_arms_fall() {
        // q positive upward: with no torque the arms must accelerate downward.
        let sut = DeltaModel::new(&RobotParams::paper());
        let z = Vector3::zeros();
        let qdd = sut.forward_dynamics(&home_q(), &z, &z).unwrap();
        assert!(qdd.iter().all(|a| *a < 0.0), "{qdd}");
    }

    #[test]
    fn when_theta_not_physical_expect_singular_forward_dynamics() {
        let p = RobotParams::paper();
        let sut = DeltaModel::with_theta(&p, Vector3::new(-1.0, -1.0, 0.0));
        let z = Vector3::zeros();
        assert_eq!(
            sut.forward_dynamics(&home_q(), &z, &z),
            Err(KinematicsError::Singular)
        );
    }

    #[test]
    fn when_torque_is_nan_expect_non_finite() {
        let sut = DeltaModel::new(&RobotParams::paper());
        let z = Vector3::zeros();
        let nan = Vector3::new(0.0, f64::NAN, 0.0);
        assert_eq!(
            sut.forward_dynamics(&home_q(), &z, &nan),
            Err(KinematicsError::NonFinite)
        );
        assert_eq!(
            sut.regressor(&home_q(), &z, &nan),
            Err(KinematicsError::NonFinite)
        );
        assert_eq!(
            sut.kinetic_energy(&home_q(), &nan),
            Err(KinematicsError::NonFinite)
        );
    }
}
