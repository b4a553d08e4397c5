//! `supervisor ethercat scan`: the bus as IgH's `ethercat slaves -v` or SOEM's slaveinfo show
//! it, and what the driver would do with each drive. Read-only: discovery takes the devices
//! to PRE-OP (the mailboxes), every object is read, nothing is written to a drive's
//! dictionary, no drive is enabled, and the bus goes back to INIT at the end.

use delta_core::config::{StackConfig, TorqueLimitObject};
use ethercrab::DcSupport;
use futures_lite::future::block_on;

use super::bus::PROFILE_402;
use super::error::EthercatError;
use super::identity::DriveId;
use super::pdo::{Assignment, ProcessLayout};
use super::probe;
use super::setup::{self, LimitUse};
use super::sii::{DcOpMode, Sii, SiiPdo};
use super::startup::Master;
use super::sync::{self, DriveSync};

/// One object the scan reads, and what it found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectRead {
    /// The object (sub-index 0).
    pub index: u16,
    /// Its CiA name.
    pub name: &'static str,
    /// Its value (`Ok(None)`: the drive says it has no such object; `Err`: the read failed).
    pub value: Result<Option<u32>, String>,
}

/// The objects the scan reads of a drive with CoE, and their sizes in bytes.
pub const OBJECTS: [(u16, &str, u8); 7] = [
    (0x1000, "device type", 4),
    (0x6502, "supported drive modes", 4),
    (setup::OBJ_MAX_TORQUE, "max torque (per mille)", 2),
    (
        setup::OBJ_POSITIVE_TORQUE_LIMIT,
        "positive torque limit (per mille)",
        2,
    ),
    (
        setup::OBJ_NEGATIVE_TORQUE_LIMIT,
        "negative torque limit (per mille)",
        2,
    ),
    (setup::OBJ_RATED_TORQUE, "motor rated torque (mN m)", 4),
    (0x603F, "error code", 2),
];

/// What the scan found of one device.
#[derive(Debug, Clone)]
pub struct DeviceScan {
    /// Position and identity.
    pub id: DriveId,
    /// Its EtherCAT state after discovery, and its AL status code.
    pub state: String,
    /// The AL status code.
    pub al_status: String,
    /// Its SII (what could be read: `Err` when it could not).
    pub sii: Result<Sii, String>,
    /// DC support of its ESC (register 0x0008).
    pub dc: &'static str,
    /// The PDOs it assigns now, by SDO (`Err`: why not; none without CoE).
    pub assignment: Option<Result<Assignment, String>>,
    /// [`OBJECTS`] (empty without CoE).
    pub objects: Vec<ObjectRead>,
    /// The axis of the configuration it is (`hardware.ethercat.axes[i].slave_position`).
    pub axis: Option<usize>,
    /// What the driver would do with it, one line each.
    pub driver: Vec<String>,
    /// Why the driver would refuse it (none: it would run it, or it is not an axis).
    pub refusal: Option<String>,
}

impl DeviceScan {
    /// The value of object `index` read, if present.
    pub fn object(&self, index: u16) -> Option<u32> {
        self.objects
            .iter()
            .find(|o| o.index == index)
            .and_then(|o| o.value.clone().ok().flatten())
    }
}

/// The bus as the scan saw it.
#[derive(Debug, Clone)]
pub struct BusScan {
    /// The interface.
    pub interface: String,
    /// Every device, in bus order.
    pub devices: Vec<DeviceScan>,
    /// Axes whose position has no device: `(axis, position)`.
    pub missing: Vec<(usize, u16)>,
    /// The synchronisation a start would run and why (or why it could not).
    pub timing: Result<String, String>,
    /// The warnings a start would log (the torque limits not written, the sync mode).
    pub warnings: Vec<String>,
}

impl BusScan {
    /// A start of `supervisor run --plant ethercat` would get past the drives' set-up (the
    /// DC checks are not made by the scan: it starts no SYNC0).
    pub fn would_start(&self) -> bool {
        self.missing.is_empty()
            && self.timing.is_ok()
            && self.devices.iter().all(|d| d.refusal.is_none())
    }
}

fn dc_support(d: DcSupport) -> &'static str {
    match d {
        DcSupport::None => "none",
        DcSupport::RefOnly => "reference clock only",
        DcSupport::Bits32 => "32-bit",
        DcSupport::Bits64 => "64-bit",
    }
}

/// Scans the bus of `cfg.hardware.ethercat.interface` (module docs). The configuration says
/// which device is which axis, and what the driver would check against.
pub fn scan(cfg: &StackConfig) -> Result<BusScan, EthercatError> {
    let e = &cfg.hardware.ethercat;
    let master = Master::open(cfg)?;
    let ids = master.ids();
    let Master { md, group } = master;
    let mut devices = Vec::with_capacity(ids.len());
    for (p, sd) in group.iter(md).enumerate() {
        let id = ids[p].clone();
        let (state, al_status) = match block_on(sd.status()) {
            Ok((s, code)) => (s.to_string(), code.to_string()),
            Err(ethercrab::error::Error::SubDevice(code)) => {
                ("error".to_string(), code.to_string())
            }
            Err(err) => ("not readable".to_string(), err.to_string()),
        };
        let sii = probe::read_sii(md, &sd, None)
            .map_err(|err| err.to_string())
            .and_then(|image| Sii::parse(&image).map_err(|err| err.to_string()));
        let coe = sii.as_ref().is_ok_and(|s| s.mailbox.coe());
        let (assignment, objects) = if coe {
            let assignment = probe::read_assignment(&sd)
                .map_err(|f| format!("SDO {:#06x}:{}: {}", f.index, f.sub, f.source));
            let objects = OBJECTS
                .iter()
                .map(|(index, name, size)| {
                    let value = if *size == 2 {
                        probe::read_object::<_, u16>(&sd, *index, 0).map(|v| v.map(u32::from))
                    } else {
                        probe::read_object::<_, u32>(&sd, *index, 0)
                    };
                    ObjectRead {
                        index: *index,
                        name,
                        value: value.map_err(|f| f.source.to_string()),
                    }
                })
                .collect();
            (Some(assignment), objects)
        } else {
            (None, Vec::new())
        };
        let axis = e
            .axes
            .iter()
            .position(|a| usize::from(a.slave_position) == p);
        let mut d = DeviceScan {
            id,
            state,
            al_status,
            sii,
            dc: dc_support(sd.dc_support()),
            assignment,
            objects,
            axis,
            driver: Vec::new(),
            refusal: None,
        };
        judge(cfg, &mut d);
        devices.push(d);
    }
    let missing = e
        .axes
        .iter()
        .enumerate()
        .filter(|(_, a)| usize::from(a.slave_position) >= devices.len())
        .map(|(i, a)| (i, a.slave_position))
        .collect();
    let axis_sync: Vec<DriveSync> = devices
        .iter()
        .filter(|d| d.axis.is_some())
        .map(|d| DriveSync {
            id: d.id.clone(),
            esc_dc: d.dc != "none",
            dc_modes: d
                .sii
                .as_ref()
                .map(|s| s.dc_modes.clone())
                .unwrap_or_default(),
        })
        .collect();
    let mut warnings: Vec<String> = devices
        .iter()
        .filter_map(|d| {
            let i = d.axis?;
            let use_ = limit_use(&e.axes[i].torque_limit_object, d).ok()?;
            (use_ == LimitUse::None && d.refusal.is_none())
                .then(|| setup::no_limit_warning(&d.id, i, &e.axes[i], cfg.safety.torque_limit_nm))
        })
        .collect();
    let timing = sync::choose(e.sync_mode, &axis_sync)
        .map(|decision| {
            warnings.extend(decision.warnings.iter().cloned());
            format!(
                "{} ({}): {}{}",
                decision.timing,
                decision.why,
                decision.timing.describe(e),
                if decision.timing.uses_sync0() {
                    "; a start checks that each drive's DC clock and SYNC0 run (the scan starts \
                     no SYNC0)"
                } else {
                    ""
                }
            )
        })
        .map_err(|r| r.to_string());
    // Back to INIT: the scan leaves the bus as a master that has gone.
    let _ = block_on(group.into_init(md));
    Ok(BusScan {
        interface: e.interface.clone(),
        devices,
        missing,
        timing,
        warnings,
    })
}

fn limit_use(asked: &TorqueLimitObject, d: &DeviceScan) -> Result<LimitUse, &'static str> {
    let has = |i| d.object(i).is_some();
    setup::torque_limit_use(
        *asked,
        has(setup::OBJ_MAX_TORQUE),
        has(setup::OBJ_POSITIVE_TORQUE_LIMIT) && has(setup::OBJ_NEGATIVE_TORQUE_LIMIT),
    )
}

/// What the driver would do with `d` (its lines and refusal), from what the scan read.
fn judge(cfg: &StackConfig, d: &mut DeviceScan) {
    let e = &cfg.hardware.ethercat;
    let Some(axis) = d.axis else {
        d.driver.push(
            "not an axis of the configuration (hardware.ethercat.axes[i].slave_position): the \
             driver leaves it as the group's other devices (its process data exchanged as \
             mapped, nothing written to it)"
                .to_string(),
        );
        return;
    };
    let a = &e.axes[axis];
    d.driver.push(format!("axis {axis}"));
    let refuse = |d: &mut DeviceScan, why: String| {
        d.driver.push(format!("refuse it: {why}"));
        d.refusal = Some(why);
    };
    let sii = match &d.sii {
        Ok(s) => s.clone(),
        Err(err) => return refuse(d, format!("its SII could not be read: {err}")),
    };
    if !sii.mailbox.coe() {
        return refuse(d, "no CoE mailbox: not a CiA 402 drive".to_string());
    }
    match d.object(0x1000) {
        Some(t) if t & 0xFFFF == PROFILE_402 => {}
        Some(t) => return refuse(d, format!("device type {t:#010x}, not profile 402")),
        None => return refuse(d, "no device type 0x1000".to_string()),
    }
    if let Some(m) = d.object(setup::OBJ_SUPPORTED_MODES)
        && m & setup::SUPPORTED_MODE_CST == 0
    {
        return refuse(
            d,
            format!("supported drive modes 0x6502 = {m:#010x}: no cyclic synchronous torque"),
        );
    }
    if sii.coe.pdo_assign() && sii.coe.pdo_config() {
        d.driver.push(
            "map its PDOs (RxPDO 0x1600 = 0x6040, 0x6071, 0x6060; TxPDO 0x1A00 = 0x6041, \
             0x6064, 0x606C, 0x6077: its SII says PDO assign and PDO config; if it refuses, its \
             own mapping is used when it has the objects)"
                .to_string(),
        );
    } else {
        match &d.assignment {
            Some(Ok(a)) => match ProcessLayout::find(a) {
                Ok(layout) => d.driver.push(format!(
                    "try to map its PDOs (its SII does not say it may be configured), else use \
                     the mapping found: {layout}"
                )),
                Err(why) => {
                    return refuse(
                        d,
                        format!(
                            "its SII does not say its PDOs may be configured, and its own \
                             mapping lacks what the driver needs: {why}"
                        ),
                    );
                }
            },
            Some(Err(err)) => return refuse(d, format!("its PDO assignment: {err}")),
            None => {}
        }
    }
    d.driver.push("mode CST (0x6060 = 10)".to_string());
    match d.object(setup::OBJ_RATED_TORQUE) {
        Some(mnm) => match setup::rated_torque_mismatch(
            a.rated_torque_mnm,
            mnm,
            e.rated_torque_tolerance_permille,
        ) {
            Some(_) if a.write_rated_torque => d.driver.push(format!(
                "write rated torque 0x6076 = {} mN m over its {mnm} (write_rated_torque = true)",
                a.rated_torque_mnm
            )),
            Some(diff) => {
                return refuse(
                    d,
                    format!(
                        "rated torque 0x6076 = {mnm} mN m, hardware.ethercat.axes[{axis}].\
                         rated_torque_mnm = {} mN m: {:.1} % apart, more than \
                         hardware.ethercat.rated_torque_tolerance_permille ({} per mille)",
                        a.rated_torque_mnm,
                        diff / 10.0,
                        e.rated_torque_tolerance_permille
                    ),
                );
            }
            None => d.driver.push(format!(
                "rated torque 0x6076 = {mnm} mN m agrees with rated_torque_mnm (checked, not \
                 written)"
            )),
        },
        None => d.driver.push(format!(
            "no rated torque 0x6076: the configured {} mN m is taken unchecked",
            a.rated_torque_mnm
        )),
    }
    match limit_use(&a.torque_limit_object, d) {
        Ok(LimitUse::None) => d.driver.push(format!(
            "torque limit: none written (torque_limit_object = \"{}\"): the gate and the \
             plant's clamp limit it",
            a.torque_limit_object.as_str()
        )),
        Ok(u) => d.driver.push(format!(
            "torque limit {} per mille to {u}",
            a.max_torque_permille
        )),
        Err(object) => {
            return refuse(
                d,
                format!(
                    "hardware.ethercat.axes[{axis}].torque_limit_object asks for {object}, \
                     which it lacks"
                ),
            );
        }
    }
    let modes: Vec<String> = sii.dc_modes.iter().map(DcOpMode::describe).collect();
    d.driver.push(format!(
        "DC: its ESC {}, its SII's op modes {}",
        d.dc,
        if modes.is_empty() {
            "none".to_string()
        } else {
            modes.join(", ")
        }
    ));
}

/// A PDO of the SII, as the scan prints it.
pub fn sii_pdo_text(p: &SiiPdo) -> String {
    let entries: Vec<String> = p
        .entries
        .iter()
        .map(|e| format!("{:#06x}:{}/{}", e.index, e.sub, e.bits))
        .collect();
    let sm = if p.sync_manager == 0xFF {
        "no SM".to_string()
    } else {
        format!("SM {}", p.sync_manager)
    };
    format!("{:#06x} ({sm}) [{}]", p.index, entries.join(", "))
}
