//! What the driver sets up on each drive in PRE-OP, and the decisions behind it (pure, so that
//! `supervisor ethercat scan` says what a start would do without doing it):
//!
//! - **PDO mapping** ([`configure_pdos`]): the driver's own mapping
//!   ([`super::pdo::Assignment::standard`]) when the drive takes it; otherwise (it refuses
//!   the SDOs, or accepts them and keeps its own) the PDOs it assigns, wherever the objects
//!   are ([`super::pdo::ProcessLayout::find`]). Refused only when a needed object is missing.
//! - **Rated torque 0x6076** ([`rated_torque_mismatch`]): read and compared with
//!   `rated_torque_mnm`, never written unless `write_rated_torque = true` (motor data: often
//!   read only, or set once from the nameplate; writing it rescales every torque of the
//!   drive).
//! - **Torque limit** ([`torque_limit_use`]): max torque 0x6072 if the drive has it, else the
//!   torque limits 0x60E0 / 0x60E1, else none (a warning names what limits the torque then);
//!   `torque_limit_object` forces one.

use core::fmt;
use core::ops::Deref;

use delta_core::config::{EthercatAxisConfig, TorqueLimitObject};
use ethercrab::{SubDevice, SubDeviceRef};
use futures_lite::future::block_on;

use super::error::EthercatError;
use super::identity::DriveId;
use super::pdo::{Assignment, ProcessLayout, RXPDO_ENTRIES, TXPDO_ENTRIES};
use super::probe::{self, SdoFailure};

/// Max torque (CiA 402), per mille of rated.
pub const OBJ_MAX_TORQUE: u16 = 0x6072;
/// Positive torque limit value, per mille of rated.
pub const OBJ_POSITIVE_TORQUE_LIMIT: u16 = 0x60E0;
/// Negative torque limit value, per mille of rated.
pub const OBJ_NEGATIVE_TORQUE_LIMIT: u16 = 0x60E1;
/// Motor rated torque, mN m.
pub const OBJ_RATED_TORQUE: u16 = 0x6076;
/// Supported drive modes (bit 9: cyclic synchronous torque).
pub const OBJ_SUPPORTED_MODES: u16 = 0x6502;
/// 0x6502's bit of CST.
pub const SUPPORTED_MODE_CST: u32 = 1 << 9;

/// Which object the driver writes the torque limit to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitUse {
    /// 0x6072.
    MaxTorque,
    /// 0x60E0 and 0x60E1.
    TorqueLimits,
    /// None: the gate and the plant's clamp limit the torque.
    None,
}

impl fmt::Display for LimitUse {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::MaxTorque => "0x6072 (max torque)",
            Self::TorqueLimits => "0x60E0/0x60E1 (positive/negative torque limit)",
            Self::None => "none",
        })
    }
}

/// The object `asked` for by `torque_limit_object`, given what the drive has; `Err(object)`
/// names the forced object the drive lacks.
pub fn torque_limit_use(
    asked: TorqueLimitObject,
    has_max_torque: bool,
    has_torque_limits: bool,
) -> Result<LimitUse, &'static str> {
    match asked {
        TorqueLimitObject::Auto if has_max_torque => Ok(LimitUse::MaxTorque),
        TorqueLimitObject::Auto if has_torque_limits => Ok(LimitUse::TorqueLimits),
        TorqueLimitObject::Auto | TorqueLimitObject::None => Ok(LimitUse::None),
        TorqueLimitObject::MaxTorque if has_max_torque => Ok(LimitUse::MaxTorque),
        TorqueLimitObject::MaxTorque => Err("0x6072"),
        TorqueLimitObject::TorqueLimits if has_torque_limits => Ok(LimitUse::TorqueLimits),
        TorqueLimitObject::TorqueLimits => Err("0x60E0/0x60E1"),
    }
}

/// How far the drive's rated torque `drive_mnm` is from the configured one, per mille of the
/// configured; `Some` when beyond `tolerance_permille`.
pub fn rated_torque_mismatch(
    configured_mnm: u32,
    drive_mnm: u32,
    tolerance_permille: u16,
) -> Option<f64> {
    let diff = (f64::from(drive_mnm) - f64::from(configured_mnm)).abs()
        / f64::from(configured_mnm.max(1))
        * 1000.0;
    (diff > f64::from(tolerance_permille)).then_some(diff)
}

/// The warning of a drive without a torque limit object.
pub fn no_limit_warning(
    id: &DriveId,
    axis: usize,
    a: &EthercatAxisConfig,
    gate_limit_nm: f64,
) -> String {
    format!(
        "{id} has no torque limit object written (hardware.ethercat.axes[{axis}].\
         torque_limit_object = \"{}\"; 0x6072 and 0x60E0/0x60E1 absent or not chosen): its \
         torque is limited only by the gate (safety.torque_limit_nm = {gate_limit_nm} N m) and \
         the plant's clamp of every command (max_torque_permille = {} per mille = {:.2} N m at \
         the joint)",
        a.torque_limit_object.as_str(),
        a.max_torque_permille,
        a.max_joint_torque_nm()
    )
}

/// What [`configure_pdos`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoSetup {
    /// The PDOs the drive assigns now.
    pub assignment: Assignment,
    /// Where the driver's objects are in them.
    pub layout: ProcessLayout,
    /// The driver's own mapping is in place (else the drive's own).
    pub mapped: bool,
    /// The SDO the drive refused, if it refused the mapping.
    pub refused: Option<String>,
}

impl PdoSetup {
    /// One line: what was mapped, or which mapping of the drive's is used.
    pub fn describe(&self) -> String {
        if self.mapped {
            format!("PDOs mapped ({})", self.layout)
        } else {
            let why = self.refused.as_deref().map_or_else(
                || "it accepted the mapping SDOs and kept its own".to_string(),
                |r| format!("it refused the PDO mapping ({r})"),
            );
            format!(
                "its own PDO mapping is used, {why}: {} ({})",
                self.assignment, self.layout
            )
        }
    }
}

fn sdo_error(id: &DriveId) -> impl Fn(SdoFailure) -> EthercatError + '_ {
    move |f| EthercatError::Sdo {
        drive: id.clone(),
        index: f.index,
        sub: f.sub,
        source: f.source,
    }
}

/// Maps the driver's PDOs when the drive takes them; else finds its objects in the drive's
/// own (module docs). PRE-OP only.
pub fn configure_pdos<S: Deref<Target = SubDevice>>(
    sd: &SubDeviceRef<'_, S>,
    id: &DriveId,
) -> Result<PdoSetup, EthercatError> {
    let before = probe::read_assignment(sd).map_err(sdo_error(id))?;
    let written = block_on(async {
        let w8 = |idx: u16, sub: u8, v: u8| async move {
            sd.sdo_write(idx, sub, v).await.map_err(|e| (idx, sub, e))
        };
        w8(0x1C12, 0, 0).await?;
        w8(0x1C13, 0, 0).await?;
        for (pdo, entries) in [
            (0x1600u16, &RXPDO_ENTRIES[..]),
            (0x1A00, &TXPDO_ENTRIES[..]),
        ] {
            w8(pdo, 0, 0).await?;
            for (k, entry) in entries.iter().enumerate() {
                let sub = k as u8 + 1;
                sd.sdo_write(pdo, sub, *entry)
                    .await
                    .map_err(|e| (pdo, sub, e))?;
            }
            w8(pdo, 0, entries.len() as u8).await?;
        }
        for (assign, pdo) in [(0x1C12u16, 0x1600u16), (0x1C13, 0x1A00)] {
            sd.sdo_write(assign, 1, pdo)
                .await
                .map_err(|e| (assign, 1, e))?;
            w8(assign, 0, 1).await?;
        }
        Ok::<(), (u16, u8, ethercrab::error::Error)>(())
    });
    let refused = written.err().map(|(index, sub, e)| {
        // Put the drive's assignment back as it was (best effort: a drive that refused the
        // first write changed nothing).
        let _ = block_on(sd.sdo_write(0x1C12, 0, before.rx.len() as u8));
        let _ = block_on(sd.sdo_write(0x1C13, 0, before.tx.len() as u8));
        format!("SDO {index:#06x}:{sub} write: {e}")
    });
    let assignment = probe::read_assignment(sd).map_err(sdo_error(id))?;
    let layout = ProcessLayout::find(&assignment).map_err(|why| EthercatError::PdoLayout {
        drive: id.clone(),
        detail: format!(
            "{why} (it assigns {assignment}{})",
            refused.as_deref().map_or_else(String::new, |r| format!(
                "; it refused the PDO mapping ({r})"
            ))
        ),
    })?;
    let mapped = refused.is_none() && assignment == Assignment::standard();
    Ok(PdoSetup {
        assignment,
        layout,
        mapped,
        refused,
    })
}

/// Checks (or, with `write_rated_torque`, writes) the rated torque 0x6076 of axis `axis`;
/// returns what it did. PRE-OP.
pub fn rated_torque<S: Deref<Target = SubDevice>>(
    sd: &SubDeviceRef<'_, S>,
    id: &DriveId,
    axis: usize,
    a: &EthercatAxisConfig,
    tolerance_permille: u16,
) -> Result<String, EthercatError> {
    if a.write_rated_torque {
        block_on(sd.sdo_write(OBJ_RATED_TORQUE, 0, a.rated_torque_mnm)).map_err(|source| {
            EthercatError::Sdo {
                drive: id.clone(),
                index: OBJ_RATED_TORQUE,
                sub: 0,
                source,
            }
        })?;
    }
    let drive_mnm: Option<u32> =
        probe::read_object(sd, OBJ_RATED_TORQUE, 0).map_err(sdo_error(id))?;
    let Some(drive_mnm) = drive_mnm else {
        return Ok(format!(
            "no rated torque 0x6076: the configured {} mN m (hardware.ethercat.axes[{axis}].\
             rated_torque_mnm) is taken as the unit of its torques, unchecked",
            a.rated_torque_mnm
        ));
    };
    if let Some(diff_permille) =
        rated_torque_mismatch(a.rated_torque_mnm, drive_mnm, tolerance_permille)
    {
        return Err(EthercatError::RatedTorque {
            drive: id.clone(),
            axis,
            drive_mnm,
            configured_mnm: a.rated_torque_mnm,
            diff_permille,
            tolerance_permille,
            written: a.write_rated_torque,
        });
    }
    Ok(if a.write_rated_torque {
        format!("rated torque 0x6076 written: {drive_mnm} mN m (write_rated_torque = true)")
    } else {
        format!(
            "rated torque 0x6076 = {drive_mnm} mN m (configured {}, within {} per mille; not \
             written)",
            a.rated_torque_mnm, tolerance_permille
        )
    })
}

/// Writes the torque limit of axis `axis` to the object [`torque_limit_use`] picks; returns
/// it. PRE-OP.
pub fn torque_limit<S: Deref<Target = SubDevice>>(
    sd: &SubDeviceRef<'_, S>,
    id: &DriveId,
    axis: usize,
    a: &EthercatAxisConfig,
) -> Result<LimitUse, EthercatError> {
    let has = |index: u16| -> Result<bool, EthercatError> {
        probe::read_object::<_, u16>(sd, index, 0)
            .map(|v| v.is_some())
            .map_err(sdo_error(id))
    };
    let asked = a.torque_limit_object;
    let has_max = matches!(
        asked,
        TorqueLimitObject::Auto | TorqueLimitObject::MaxTorque
    ) && has(OBJ_MAX_TORQUE)?;
    let has_limits = (asked == TorqueLimitObject::TorqueLimits
        || (asked == TorqueLimitObject::Auto && !has_max))
        && has(OBJ_POSITIVE_TORQUE_LIMIT)?
        && has(OBJ_NEGATIVE_TORQUE_LIMIT)?;
    let use_ = torque_limit_use(asked, has_max, has_limits).map_err(|object| {
        EthercatError::TorqueLimitObject {
            drive: id.clone(),
            axis,
            object,
        }
    })?;
    let write = |index: u16| {
        block_on(sd.sdo_write(index, 0, a.max_torque_permille)).map_err(|source| {
            EthercatError::Sdo {
                drive: id.clone(),
                index,
                sub: 0,
                source,
            }
        })
    };
    match use_ {
        LimitUse::MaxTorque => write(OBJ_MAX_TORQUE)?,
        LimitUse::TorqueLimits => {
            write(OBJ_POSITIVE_TORQUE_LIMIT)?;
            write(OBJ_NEGATIVE_TORQUE_LIMIT)?;
        }
        LimitUse::None => {}
    }
    Ok(use_)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_auto_expect_6072_then_60e0_then_none_and_forced_objects_required() {
        use TorqueLimitObject as T;
        assert_eq!(
            torque_limit_use(T::Auto, true, true),
            Ok(LimitUse::MaxTorque)
        );
        assert_eq!(
            torque_limit_use(T::Auto, false, true),
            Ok(LimitUse::TorqueLimits)
        );
        assert_eq!(torque_limit_use(T::Auto, false, false), Ok(LimitUse::None));
        assert_eq!(torque_limit_use(T::None, true, true), Ok(LimitUse::None));
        assert_eq!(
            torque_limit_use(T::TorqueLimits, true, true),
            Ok(LimitUse::TorqueLimits)
        );
        assert_eq!(torque_limit_use(T::MaxTorque, false, true), Err("0x6072"));
        assert_eq!(
            torque_limit_use(T::TorqueLimits, true, false),
            Err("0x60E0/0x60E1")
        );
    }

    #[test]
    fn when_the_rated_torques_differ_beyond_the_tolerance_expect_the_difference() {
        assert_eq!(rated_torque_mismatch(1000, 1000, 0), None);
        assert_eq!(rated_torque_mismatch(1000, 1010, 10), None);
        let d = rated_torque_mismatch(2390, 1000, 10).expect("58 %");
        assert!((d - 581.59).abs() < 0.01, "{d}");
        assert!(rated_torque_mismatch(1000, 1011, 10).is_some());
    }

    #[test]
    fn when_no_limit_object_expect_the_warning_to_name_the_gate_and_the_clamp() {
        let a = EthercatAxisConfig {
            rated_torque_mnm: 1000,
            max_torque_permille: 3000,
            ..EthercatAxisConfig::default()
        };
        let w = no_limit_warning(&DriveId::default(), 2, &a, 23.0);
        for part in [
            "hardware.ethercat.axes[2].torque_limit_object",
            "safety.torque_limit_nm = 23 N m",
            "max_torque_permille = 3000",
            "30.00 N m",
        ] {
            assert!(w.contains(part), "{part}: {w}");
        }
    }
}
