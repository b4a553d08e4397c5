//! `supervisor model`: evaluates the Delta model at one point and prints every quantity.
//!
//! - `supervisor model --q Q1,Q2,Q3 [--qd A,B,C] [--qdd A,B,C] [--json]`: FK `x_m`, the
//!   Jacobian `J` (row i = `dX_i/dq`), `Jdot`, the mass matrix `M`, `C(q, qdot) qdot`, `G(q)`,
//!   the regressor `Y(q, qdot, qddot)`, `Theta` and `Y Theta` (the inverse dynamics). Missing
//!   velocities and accelerations are zero.
//! - `supervisor model --x X,Y,Z [--json]`: the plate position and its IK `q_rad`.
//!
//! Conventions and units are those of `MODEL.md` (q positive upward, elbow-out IK, plate
//! below the elbows; m, rad, s, N m). The robot is `robot` of the resolved configuration.
//! Input that names no valid point (malformed or non-finite numbers, an unreachable point, a
//! singular configuration) is an error whose [`ModelCmdError::exit_code`] is 2.

use std::fmt::Write as _;
use std::io::Write as _;

use crate::cli::ModelArgs;
use crate::outcome::{CommandError, CommandResult, Outcome};
use delta_core::config::StackConfig;
use delta_core::dynamics::DeltaModel;
use delta_core::kinematics::KinematicsError;
use delta_core::{Matrix3, Vector3};
use serde_json::{Value, json};
use thiserror::Error;

/// Why `supervisor model` could not answer.
#[derive(Debug, Error)]
pub enum ModelCmdError {
    /// An argument is not three comma-separated finite numbers.
    #[error("--{flag} {value:?}: {reason} (expected three comma-separated finite numbers)")]
    BadVector {
        /// The flag, without dashes.
        flag: &'static str,
        /// The text given.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Neither `--q` nor `--x` was given (clap normally refuses this first).
    #[error("give either --q Q1,Q2,Q3 or --x X,Y,Z")]
    NoPoint,
    /// Both `--q` and `--x` were given (clap normally refuses this first).
    #[error("--q and --x are mutually exclusive")]
    BothPoints,
    /// `--qd` or `--qdd` without `--q`.
    #[error("--qd and --qdd need --q")]
    VelocityWithoutQ,
    /// The configuration's robot is not valid.
    #[error("invalid robot parameters: {0}")]
    Robot(String),
    /// The model has no value at this point.
    #[error("{what} at {at}: {source}")]
    Model {
        /// The quantity being computed.
        what: &'static str,
        /// The input point, formatted with its unit.
        at: String,
        /// Why it failed.
        #[source]
        source: KinematicsError,
    },
    /// Writing to stdout failed.
    #[error("cannot write the output: {0}")]
    Output(#[from] std::io::Error),
}

impl ModelCmdError {
    /// Exit code for `main`: 2 for input that names no valid point (bad numbers, unreachable,
    /// singular), 1 for an output failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Self::Output(_) => 1,
            _ => 2,
        }
    }
}

/// What was asked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ModelQuery {
    /// Everything at a joint state.
    Joint {
        /// Joint angles, rad.
        q_rad: Vector3<f64>,
        /// Joint velocities, rad/s.
        qd_radps: Vector3<f64>,
        /// Joint accelerations, rad/s^2.
        qdd_radps2: Vector3<f64>,
    },
    /// IK of a plate position.
    Cartesian {
        /// Plate centre, m.
        x_m: Vector3<f64>,
    },
}

/// The model evaluated at a joint state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointReport {
    /// Joint angles, rad.
    pub q_rad: Vector3<f64>,
    /// Joint velocities, rad/s.
    pub qd_radps: Vector3<f64>,
    /// Joint accelerations, rad/s^2.
    pub qdd_radps2: Vector3<f64>,
    /// FK, m.
    pub x_m: Vector3<f64>,
    /// Plate velocity `J qdot`, m/s.
    pub xd_mps: Vector3<f64>,
    /// `J`, m/rad.
    pub jacobian: Matrix3<f64>,
    /// `Jdot`, m/(rad s).
    pub jacobian_dot: Matrix3<f64>,
    /// `M(q)`, kg m^2.
    pub mass_matrix: Matrix3<f64>,
    /// `C(q, qdot) qdot`, N m.
    pub coriolis_qd_nm: Vector3<f64>,
    /// `G(q)`, N m.
    pub gravity_nm: Vector3<f64>,
    /// `Y(q, qdot, qddot)`, columns for `[I_arm, m_tp, m_req]`.
    pub regressor: Matrix3<f64>,
    /// `Theta = [I_arm (kg m^2), m_tp (kg), m_req (kg m)]`.
    pub theta: Vector3<f64>,
    /// `Y Theta = M qddot + C qdot + G`, N m.
    pub inverse_dynamics_nm: Vector3<f64>,
}

/// The answer of `supervisor model`.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelReport {
    /// For `--q` (boxed: it is much larger than the other variant).
    Joint(Box<JointReport>),
    /// For `--x`.
    Cartesian {
        /// Plate centre, m.
        x_m: Vector3<f64>,
        /// IK (elbow out), rad.
        q_rad: Vector3<f64>,
    },
}

/// Parses "a,b,c" into three finite numbers.
pub fn parse_vector3(flag: &'static str, text: &str) -> Result<Vector3<f64>, ModelCmdError> {
    let bad = |reason: String| ModelCmdError::BadVector {
        flag,
        value: text.to_owned(),
        reason,
    };
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(bad(format!("{} values", parts.len())));
    }
    let mut v = Vector3::zeros();
    for (i, p) in parts.iter().enumerate() {
        let x: f64 = p
            .parse()
            .map_err(|_| bad(format!("{p:?} is not a number")))?;
        if !x.is_finite() {
            return Err(bad(format!("{p:?} is not finite")));
        }
        v[i] = x;
    }
    Ok(v)
}

/// Turns the arguments into a query (checks the numbers and the flag combination).
pub fn parse_query(args: &ModelArgs) -> Result<ModelQuery, ModelCmdError> {
    match (&args.q, &args.x) {
        (Some(_), Some(_)) => Err(ModelCmdError::BothPoints),
        (None, None) => Err(ModelCmdError::NoPoint),
        (None, Some(x)) => {
            if args.qd.is_some() || args.qdd.is_some() {
                return Err(ModelCmdError::VelocityWithoutQ);
            }
            Ok(ModelQuery::Cartesian {
                x_m: parse_vector3("x", x)?,
            })
        }
        (Some(q), None) => {
            let opt = |flag, t: &Option<String>| {
                t.as_deref()
                    .map_or(Ok(Vector3::zeros()), |t| parse_vector3(flag, t))
            };
            Ok(ModelQuery::Joint {
                q_rad: parse_vector3("q", q)?,
                qd_radps: opt("qd", &args.qd)?,
                qdd_radps2: opt("qdd", &args.qdd)?,
            })
        }
    }
}

fn fmt_v(v: &Vector3<f64>) -> String {
    format!("[{}, {}, {}]", v[0], v[1], v[2])
}

/// Evaluates the model of `cfg.robot` for a query.
pub fn evaluate(query: &ModelQuery, cfg: &StackConfig) -> Result<ModelReport, ModelCmdError> {
    cfg.robot.validate().map_err(ModelCmdError::Robot)?;
    let model = DeltaModel::new(&cfg.robot);
    match *query {
        ModelQuery::Cartesian { x_m } => {
            let q_rad = model
                .kin
                .inverse(&x_m)
                .map_err(|source| ModelCmdError::Model {
                    what: "inverse kinematics",
                    at: format!("x_m = {}", fmt_v(&x_m)),
                    source,
                })?;
            Ok(ModelReport::Cartesian { x_m, q_rad })
        }
        ModelQuery::Joint {
            q_rad,
            qd_radps,
            qdd_radps2,
        } => {
            let at = || format!("q_rad = {}", fmt_v(&q_rad));
            let err = |what| {
                move |source| ModelCmdError::Model {
                    what,
                    at: at(),
                    source,
                }
            };
            let st = model
                .kin
                .state(&q_rad, &qd_radps)
                .map_err(err("kinematics (FK, J, Jdot)"))?;
            let mass_matrix = model.mass_matrix(&q_rad).map_err(err("mass matrix"))?;
            let coriolis_qd_nm = model
                .coriolis_qd(&q_rad, &qd_radps)
                .map_err(err("Coriolis torque"))?;
            let gravity_nm = model.gravity(&q_rad).map_err(err("gravity torque"))?;
            let regressor = model
                .regressor(&q_rad, &qd_radps, &qdd_radps2)
                .map_err(err("regressor"))?;
            Ok(ModelReport::Joint(Box::new(JointReport {
                q_rad,
                qd_radps,
                qdd_radps2,
                x_m: st.x_m,
                xd_mps: st.xd_mps,
                jacobian: st.j,
                jacobian_dot: st.jdot,
                mass_matrix,
                coriolis_qd_nm,
                gravity_nm,
                regressor,
                theta: model.theta,
                inverse_dynamics_nm: regressor * model.theta,
            })))
        }
    }
}

/// `x + 0.0` turns -0.0 into 0.0 (nothing else changes).
fn json_v(v: &Vector3<f64>) -> Value {
    json!([v[0] + 0.0, v[1] + 0.0, v[2] + 0.0])
}

fn json_m(m: &Matrix3<f64>) -> Value {
    Value::Array((0..3).map(|i| json_v(&m.row(i).transpose())).collect())
}

impl ModelReport {
    /// The report as one JSON object (matrices as arrays of rows).
    pub fn to_json(&self) -> Value {
        match self {
            Self::Cartesian { x_m, q_rad } => json!({ "x_m": json_v(x_m), "q_rad": json_v(q_rad) }),
            Self::Joint(r) => json!({
                "q_rad": json_v(&r.q_rad),
                "qd_radps": json_v(&r.qd_radps),
                "qdd_radps2": json_v(&r.qdd_radps2),
                "x_m": json_v(&r.x_m),
                "xd_mps": json_v(&r.xd_mps),
                "jacobian": json_m(&r.jacobian),
                "jacobian_dot": json_m(&r.jacobian_dot),
                "mass_matrix": json_m(&r.mass_matrix),
                "coriolis_qd_nm": json_v(&r.coriolis_qd_nm),
                "gravity_nm": json_v(&r.gravity_nm),
                "regressor": json_m(&r.regressor),
                "theta": json_v(&r.theta),
                "inverse_dynamics_nm": json_v(&r.inverse_dynamics_nm),
            }),
        }
    }

    /// The report as an aligned, human-readable table with units.
    pub fn to_table(&self) -> String {
        const W: usize = 34;
        let mut out = String::new();
        let vrow = |out: &mut String, name: &str, v: &Vector3<f64>| {
            let v = v.map(|x| x + 0.0); // -0.0 prints as 0
            let _ = writeln!(
                out,
                "{name:<W$} {:>15.9} {:>15.9} {:>15.9}",
                v[0], v[1], v[2]
            );
        };
        let mrow = |out: &mut String, name: &str, m: &Matrix3<f64>| {
            for i in 0..3 {
                let label = if i == 0 { name } else { "" };
                vrow(out, label, &m.row(i).transpose());
            }
        };
        match self {
            Self::Cartesian { x_m, q_rad } => {
                vrow(&mut out, "x_m (plate centre, m)", x_m);
                vrow(&mut out, "q_rad (IK, elbow out, rad)", q_rad);
                vrow(&mut out, "q_deg (IK, deg)", &q_rad.map(f64::to_degrees));
            }
            Self::Joint(r) => {
                vrow(&mut out, "q_rad (rad)", &r.q_rad);
                vrow(&mut out, "qd_radps (rad/s)", &r.qd_radps);
                vrow(&mut out, "qdd_radps2 (rad/s^2)", &r.qdd_radps2);
                vrow(&mut out, "x_m (FK, m)", &r.x_m);
                vrow(&mut out, "xd_mps (J qd, m/s)", &r.xd_mps);
                mrow(&mut out, "jacobian (row i = dX_i/dq, m/rad)", &r.jacobian);
                mrow(&mut out, "jacobian_dot (m/(rad s))", &r.jacobian_dot);
                mrow(&mut out, "mass_matrix (kg m^2)", &r.mass_matrix);
                vrow(&mut out, "coriolis_qd_nm (C qd, N m)", &r.coriolis_qd_nm);
                vrow(&mut out, "gravity_nm (G, N m)", &r.gravity_nm);
                mrow(
                    &mut out,
                    "regressor (cols I_arm, m_tp, m_req)",
                    &r.regressor,
                );
                vrow(&mut out, "theta (kg m^2, kg, kg m)", &r.theta);
                vrow(
                    &mut out,
                    "inverse_dynamics_nm (Y theta, N m)",
                    &r.inverse_dynamics_nm,
                );
            }
        }
        out
    }
}

/// The JSON object `supervisor model --json` prints.
pub fn model_json(args: &ModelArgs, cfg: &StackConfig) -> Result<Value, ModelCmdError> {
    Ok(evaluate(&parse_query(args)?, cfg)?.to_json())
}

/// Runs `supervisor model`: prints the table (or JSON with `--json`) on stdout. On error
/// nothing is printed; the error is bad input unless stdout failed
/// ([`ModelCmdError::exit_code`]).
pub fn run(args: &ModelArgs, cfg: &StackConfig) -> CommandResult {
    print_model(args, cfg).map_err(|e| match e.exit_code() {
        2 => CommandError::bad_input(&e),
        _ => CommandError::failed(&e),
    })?;
    Ok(Outcome::Success)
}

fn print_model(args: &ModelArgs, cfg: &StackConfig) -> Result<(), ModelCmdError> {
    let report = evaluate(&parse_query(args)?, cfg)?;
    let text = if args.json {
        let mut s = report.to_json().to_string();
        s.push('\n');
        s
    } else {
        report.to_table()
    };
    let mut stdout = std::io::stdout().lock();
    stdout.write_all(text.as_bytes())?;
    stdout.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        args: ModelArgs,
    }

    fn args_q(q: &str) -> ModelArgs {
        ModelArgs {
            q: Some(q.into()),
            ..ModelArgs::default()
        }
    }

    fn vec_of(v: &Value) -> Vector3<f64> {
        let a = v.as_array().unwrap();
        Vector3::new(
            a[0].as_f64().unwrap(),
            a[1].as_f64().unwrap(),
            a[2].as_f64().unwrap(),
        )
    }

    #[test]
    fn when_x_at_home_then_q_of_it_expect_round_trip_through_json() {
        let cfg = StackConfig::default();
        let sut = model_json(
            &ModelArgs {
                x: Some("0,0,-0.42".into()),
                ..ModelArgs::default()
            },
            &cfg,
        )
        .unwrap();
        let q = vec_of(&sut["q_rad"]);
        assert!((q[0] - q[1]).abs() < 1e-12 && (q[0] - q[2]).abs() < 1e-12);
        let arg = format!("{},{},{}", q[0], q[1], q[2]);
        let back = model_json(&args_q(&arg), &cfg).unwrap();
        let x = vec_of(&back["x_m"]);
        assert!((x - Vector3::new(0.0, 0.0, -0.42)).amax() < 1e-12, "{x}");
    }

    #[test]
    fn when_q_given_expect_every_key_and_consistent_inverse_dynamics() {
        let cfg = StackConfig::default();
        let sut = model_json(
            &ModelArgs {
                q: Some("-0.3,-0.2,-0.25".into()),
                qd: Some("1,-1,0.5".into()),
                qdd: Some("10,0,-5".into()),
                ..ModelArgs::default()
            },
            &cfg,
        )
        .unwrap();
        for key in [
            "q_rad",
            "x_m",
            "jacobian",
            "jacobian_dot",
            "mass_matrix",
            "coriolis_qd_nm",
            "gravity_nm",
            "regressor",
            "theta",
            "inverse_dynamics_nm",
        ] {
            assert!(sut.get(key).is_some(), "missing {key}");
        }
        assert_eq!(sut["jacobian"].as_array().unwrap().len(), 3);
        let m = DeltaModel::new(&cfg.robot);
        let q = Vector3::new(-0.3, -0.2, -0.25);
        let tau = m
            .inverse_dynamics(
                &q,
                &Vector3::new(1.0, -1.0, 0.5),
                &Vector3::new(10.0, 0.0, -5.0),
            )
            .unwrap();
        assert!((vec_of(&sut["inverse_dynamics_nm"]) - tau).amax() < 1e-12);
    }

    #[test]
    fn when_no_velocities_given_expect_zero_coriolis_and_gravity_only() {
        let cfg = StackConfig::default();
        let sut = model_json(&args_q("-0.3,-0.2,-0.25"), &cfg).unwrap();
        assert_eq!(vec_of(&sut["coriolis_qd_nm"]), Vector3::zeros());
        assert!((vec_of(&sut["inverse_dynamics_nm"]) - vec_of(&sut["gravity_nm"])).amax() < 1e-12);
    }

    #[test]
    fn when_point_unreachable_expect_exit_code_2() {
        let cfg = StackConfig::default();
        let err = model_json(
            &ModelArgs {
                x: Some("0,0,-2".into()),
                ..ModelArgs::default()
            },
            &cfg,
        )
        .unwrap_err();
        assert!(matches!(
            err,
            ModelCmdError::Model {
                source: KinematicsError::Unreachable { .. },
                ..
            }
        ));
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains("out of reach"), "{err}");
        // Above the base: each arm reaches it, but only in the other assembly mode.
        let above = ModelArgs {
            x: Some("0,0,0.3".into()),
            ..ModelArgs::default()
        };
        let err = model_json(&above, &cfg).unwrap_err();
        assert_eq!(err.exit_code(), 2, "{err}");
    }

    #[test]
    fn when_number_malformed_or_not_finite_expect_exit_code_2() {
        let cfg = StackConfig::default();
        for bad in [
            "0.1,abc,0.2",
            "0.1,0.2",
            "0.1,0.2,0.3,0.4",
            "nan,0,0",
            "0,inf,0",
            "",
        ] {
            let err = model_json(&args_q(bad), &cfg).unwrap_err();
            assert!(
                matches!(err, ModelCmdError::BadVector { flag: "q", .. }),
                "{bad}: {err}"
            );
            assert_eq!(err.exit_code(), 2);
        }
    }

    #[test]
    fn when_negative_values_on_command_line_expect_parsed() {
        let sut = Cli::try_parse_from(["t", "--q", "-0.3,-0.2,-0.25", "--qd", "-1,0,0", "--json"])
            .unwrap()
            .args;
        assert_eq!(sut.q.as_deref(), Some("-0.3,-0.2,-0.25"));
        assert_eq!(sut.qd.as_deref(), Some("-1,0,0"));
        assert!(sut.json);
    }

    #[test]
    fn when_both_or_neither_point_given_expect_clap_error() {
        assert!(Cli::try_parse_from(["t", "--q", "0,0,0", "--x", "0,0,-0.4"]).is_err());
        assert!(Cli::try_parse_from(["t"]).is_err());
        assert!(Cli::try_parse_from(["t", "--x", "0,0,-0.4", "--qd", "0,0,0"]).is_err());
    }

    #[test]
    fn when_table_requested_expect_units_and_every_quantity() {
        let cfg = StackConfig::default();
        let sut = evaluate(&parse_query(&args_q("-0.3,-0.2,-0.25")).unwrap(), &cfg)
            .unwrap()
            .to_table();
        for label in [
            "x_m (FK, m)",
            "jacobian",
            "mass_matrix (kg m^2)",
            "gravity_nm",
            "regressor",
        ] {
            assert!(sut.contains(label), "missing {label} in\n{sut}");
        }
        assert_eq!(sut.lines().count(), 5 + 3 * 4 + 4);
    }
}
