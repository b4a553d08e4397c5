//! `virtual_drive`: an EtherCAT slave emulator on a raw AF_PACKET socket, test equipment: three ESCs in a chain (a frame passes through each in order, then comes back),
//! each a 64 KiB register and process RAM space, with a simulated CiA 402 drive behind it. It
//! answers masters as a drive does (SOEM's and ethercrab's, checked by the tests; what it
//! conforms to and what it does not model: docs/ETHERCAT.md, "The virtual drive").
//!
//! What it implements:
//! - the datagram commands (APRD/APWR/APRW, FPRD/FPWR/FPRW, BRD/BWR/BRW, LRD/LWR/LRW through
//!   the FMMUs, ARMW/FRMW) with auto-increment addressing and working counters;
//! - the AL state machine (AL control 0x0120 -> AL status 0x0130 and AL status code 0x0134):
//!   one step up at a time (INIT -> PRE-OP -> SAFE-OP -> OP), any step down; a transition is
//!   refused with the error flag and a code when its SyncManagers are not as the SII and the
//!   mapping say (0x0016 mailbox, 0x001D outputs, 0x001E inputs), for a step it cannot take
//!   (0x0011), an unknown state (0x0012), bootstrap (0x0013), a DC activation without a cycle
//!   time (0x0030); a request while the error flag is set is ignored unless it acknowledges
//!   it (bit 4) or asks for INIT;
//! - the SII (EEPROM) read interface over the image of [`sii`] (identity, mailbox, CoE details,
//!   strings, general, FMMU, SyncManager, PDO and DC categories; its CRC);
//! - the DC registers masters use (receive time latch, system time with offset, SYNC0/SYNC1);
//! - the mailbox (SM0 write / SM1 read, with the answers of several fragments in turn) and the
//!   CoE server of [`coe`] over the object dictionary of [`od`];
//! - the process data as the dictionary maps it (0x1C12 / 0x1C13 and the PDOs they assign,
//!   fixed at PRE-OP -> SAFE-OP), and in each exchange the drive: controlword through the
//!   CiA 402 transitions (`ethercat::cia402::drive_transition`), target torque
//!   (limited to the max torque 0x6072, scaled by its rated torque 0x6076) into a unit-inertia
//!   motor integrated at the frame times, or into the simulated robot ([`Bus::with_robot`]);
//!   statusword, position, velocity, torque and error code back, in the dictionary and the
//!   inputs alike.
//!
//! Used in process by `tests/tests/ethercat_driver.rs` and the fuzz targets, and as a process,
//! the binary `virtual_drive` ([`cli`]: the stack's tests, and users without hardware). Test
//! equipment: neither the plant's nor the supervisor's binary contains it.

pub mod cli;
pub mod coe;
pub mod od;
pub mod sii;

use std::collections::VecDeque;
use std::time::Instant;

use delta_core::Vector3;
use delta_core::config::{EthercatAxisConfig, StackConfig};
use delta_core::plant::Plant;
use ethercat::cia402::{State, drive_transition};
use ethercat::units::AxisScale;

use coe::{CoeServer, MAILBOX_HEADER, Reply};
use od::{Dictionary, DriveIdentity};

const MEM: usize = 0x1_0000;
const MBX_OUT: u16 = 0x1000; // SM0: master -> slave
const MBX_IN: u16 = 0x1080; // SM1: slave -> master
const MBX_LEN: u16 = 128;
const PD_OUT: u16 = 0x1100; // SM2
const PD_IN: u16 = 0x1180; // SM3

/// The drives' vendor id, product code and revision (SII and 0x1018).
pub const VENDOR_ID: u32 = 0x0ECA;
/// Product code.
pub const PRODUCT_CODE: u32 = 0x0402;
/// Revision.
pub const REVISION: u32 = 1;
/// The device name (SII and 0x1008).
pub const DEVICE_NAME: &str = "ecat-virtual-drive";

/// AL states (AL control / AL status bits 0-3).
pub mod al {
    /// INIT.
    pub const INIT: u8 = 1;
    /// PRE-OP.
    pub const PRE_OP: u8 = 2;
    /// BOOT.
    pub const BOOT: u8 = 3;
    /// SAFE-OP.
    pub const SAFE_OP: u8 = 4;
    /// OP.
    pub const OP: u8 = 8;
    /// AL status bit 4: error indication (AL control bit 4: its acknowledgement).
    pub const ERROR: u16 = 0x10;
}

/// AL status codes the ESC gives (ETG.1000.6 Table 11).
pub mod al_status_code {
    /// Invalid requested state change.
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    /// Unknown requested state.
    pub const UNKNOWN_STATE: u16 = 0x0012;
    /// Bootstrap not supported.
    pub const NO_BOOTSTRAP: u16 = 0x0013;
    /// Invalid mailbox configuration (INIT -> PRE-OP).
    pub const INVALID_MAILBOX: u16 = 0x0016;
    /// Invalid output configuration.
    pub const INVALID_OUTPUTS: u16 = 0x001D;
    /// Invalid input configuration.
    pub const INVALID_INPUTS: u16 = 0x001E;
    /// Invalid DC SYNC configuration.
    pub const INVALID_DC_SYNC: u16 = 0x0030;
}

/// The CiA 402 error code (0x603F) of the drive fault the emulator injects ([`Slave::fault`]):
/// continuous over current (device output side).
pub const FAULT_ERROR_CODE: u16 = 0x2310;

/// One mapped entry of the process data: the object, and where it is in the SyncManager.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Mapped {
    index: u16,
    sub: u8,
    offset: usize,
    len: usize,
}

/// The process data layout `assign` (0x1C12 or 0x1C13) gives, in bytes; none when it maps an
/// entry that is missing or not whole bytes.
fn layout(od: &Dictionary, assign: u16) -> Option<Vec<Mapped>> {
    let mut out = Vec::new();
    let mut offset = 0;
    for k in 1..=od.uint(assign, 0) as u8 {
        let pdo = od.uint(assign, k) as u16;
        for e in od.mapped(pdo) {
            let (index, sub, bits) = ((e >> 16) as u16, (e >> 8) as u8, (e & 0xFF) as usize);
            if bits % 8 != 0 || od.value(index, sub).map(<[u8]>::len) != Some(bits / 8) {
                return None;
            }
            out.push(Mapped {
                index,
                sub,
                offset,
                len: bits / 8,
            });
            offset += bits / 8;
        }
    }
    Some(out)
}

/// One emulated drive (ESC + CiA 402 behind it).
#[derive(Debug)]
pub struct Slave {
    mem: Vec<u8>,
    sii: Vec<u8>,
    identity: DriveIdentity,
    od: Dictionary,
    coe: CoeServer,
    /// Mailbox answers not yet in SM1 (the fragments after the first).
    replies: VecDeque<Reply>,
    /// The outputs (SM2) and inputs (SM3) as mapped.
    outputs_map: Vec<Mapped>,
    inputs_map: Vec<Mapped>,
    state: State,
    last_cw: u16,
    /// Motor position, counts (f64), velocity counts/s.
    pub pos: f64,
    /// Velocity, counts/s.
    pub vel: f64,
    /// The torque the drive applies, per mille.
    pub torque: i16,
    /// The target torque of the last outputs while in Operation enabled (0 otherwise), per
    /// mille, within the max torque (0x6072): applied at the next SYNC0 by a drive of the robot
    /// (at once without SYNC0).
    target_torque: i16,
    last_t: Option<f64>,
    /// Counts/s^2 per per mille of torque.
    pub accel_per_permille: f64,
    mbx_counter: u8,
    /// Every change of the controlword received, in order.
    pub cw_history: Vec<u16>,
    /// The motion comes from [`Bus`]'s robot, not the drive's own motor.
    external_motion: bool,
    /// How the drive answers the master's PDO mapping ([`PdoMode`]).
    pdo_mode: PdoMode,
    /// The ESC refuses OP: a request for it leaves the AL state in SAFE-OP with the error
    /// indication and an AL status code.
    pub refuse_op: bool,
    /// Largest |target torque| the master sent in any process data (per mille).
    pub max_abs_target: i16,
    /// The master ever sent enable operation (controlword 0x000F in the low bits).
    pub enable_operation_seen: bool,
    /// The CiA 402 error code (0x603F): [`FAULT_ERROR_CODE`] from a fault to its reset.
    error_code: u16,
    /// The SYNC0 start time the master wrote to 0x0990 (system time): a read of 0x0990
    /// answers the next pulse once SYNC0 runs, as an ESC does (ETG.1000.4, the DC registers;
    /// the driver checks that the pulses advance).
    sync0_start: u64,
}

/// How a drive answers the master's PDO mapping SDOs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoMode {
    /// Stores what the master writes (a configurable mapping).
    Configurable,
    /// Accepts the writes but keeps its own fixed mapping: the TxPDO 0x1A00 without torque
    /// actual (statusword, position, velocity: 10 input bytes, not 12). Not what a conformant
    /// drive does (it refuses them): a foreign drive that says nothing.
    Fixed,
    /// The same fixed mapping, its objects read only: aborts every write to 0x1600, 0x1A00,
    /// 0x1C12, 0x1C13 (0x06010002), and the SII does not claim PDO assignment or configuration.
    Refuse,
    /// As [`PdoMode::Refuse`], its RxPDO without the target torque 0x6071
    /// ([`FIXED_RXPDO_NO_TORQUE`]: a drive set up for another mode): a drive the driver must
    /// refuse, naming the object it lacks.
    RefuseNoTorque,
}

impl PdoMode {
    /// Aborts the mapping SDOs (its mapping is read only).
    pub fn refuses_writes(self) -> bool {
        matches!(self, PdoMode::Refuse | PdoMode::RefuseNoTorque)
    }
}

/// The fixed RxPDO of [`PdoMode::RefuseNoTorque`]: controlword and mode, no target torque.
pub const FIXED_RXPDO_NO_TORQUE: [u32; 2] = [0x6040_0010, 0x6060_0008];
/// The fixed mapping of [`PdoMode::Fixed`] and [`PdoMode::Refuse`].
pub const FIXED_RXPDO: [u32; 3] = [0x6040_0010, 0x6071_0010, 0x6060_0008];
/// Its TxPDO: statusword, position, velocity (no torque actual).
pub const FIXED_TXPDO: [u32; 3] = [0x6041_0010, 0x6064_0020, 0x606C_0020];

fn put16(m: &mut [u8], a: usize, v: u16) {
    m[a..a + 2].copy_from_slice(&v.to_le_bytes());
}
fn get16(m: &[u8], a: usize) -> u16 {
    u16::from_le_bytes([m[a], m[a + 1]])
}

/// The SyncManagers of the drives.
const SM_LAYOUT: sii::Layout = sii::Layout {
    mailbox_out: (MBX_OUT, MBX_LEN),
    mailbox_in: (MBX_IN, MBX_LEN),
    outputs: PD_OUT,
    inputs: PD_IN,
};

/// The text of 0x2000 for a drive of `axis`.
fn axis_text(axis: &EthercatAxisConfig) -> String {
    format!(
        "virtual_drive, test equipment: a CiA 402 drive in cyclic synchronous torque \
         mode; counts_per_rev {}, gear_ratio {}, direction {}, zero_offset_rad {}, \
         rated_torque_mnm {}, max_torque_permille {}",
        axis.counts_per_rev,
        axis.gear_ratio,
        axis.direction,
        axis.zero_offset_rad,
        axis.rated_torque_mnm,
        axis.max_torque_permille,
    )
}

impl Slave {
    /// A drive with serial number `serial`, rated and max torque of a default axis.
    pub fn new(serial: u32) -> Self {
        let axis = EthercatAxisConfig::default();
        let identity = DriveIdentity {
            vendor_id: VENDOR_ID,
            product_code: PRODUCT_CODE,
            revision: REVISION,
            serial,
            name: DEVICE_NAME,
            rated_torque_mnm: axis.rated_torque_mnm,
            max_torque_permille: axis.max_torque_permille,
            configuration: axis_text(&axis),
        };
        let mut mem = vec![0u8; MEM];
        mem[0x0000] = 0x11; // ESC type
        mem[0x0004] = 8; // FMMUs
        mem[0x0005] = 8; // SMs
        put16(&mut mem, 0x0008, 0x000D); // FMMU bit ops, DC, 64-bit DC
        put16(&mut mem, 0x0130, u16::from(al::INIT));
        put16(&mut mem, 0x0140, sii::PDI_CONTROL); // loaded from the SII
        put16(&mut mem, 0x0502, 0x0040); // EEPROM: 8-byte reads, idle
        let od = Dictionary::cia402_drive(&identity);
        let mut s = Self {
            mem,
            sii: Vec::new(),
            identity,
            od,
            coe: CoeServer::default(),
            replies: VecDeque::new(),
            outputs_map: Vec::new(),
            inputs_map: Vec::new(),
            state: State::SwitchOnDisabled,
            last_cw: 0,
            pos: 0.0,
            vel: 0.0,
            torque: 0,
            target_torque: 0,
            last_t: None,
            accel_per_permille: 1000.0,
            mbx_counter: 0,
            cw_history: Vec::new(),
            external_motion: false,
            pdo_mode: PdoMode::Configurable,
            refuse_op: false,
            max_abs_target: 0,
            enable_operation_seen: false,
            error_code: 0,
            sync0_start: 0,
        };
        s.rebuild();
        s
    }

    /// The SII image and the process data layout, from the dictionary as it is.
    fn rebuild(&mut self) {
        use sii::coe_details as c;
        let mut coe = c::SDO | c::SDO_INFO | c::COMPLETE_ACCESS;
        if !self.pdo_mode.refuses_writes() {
            coe |= c::PDO_ASSIGN | c::PDO_CONFIG;
        }
        let fixed = self.pdo_mode != PdoMode::Configurable;
        self.sii = sii::image(&self.identity, &SM_LAYOUT, coe, &self.od, fixed);
        self.outputs_map = layout(&self.od, 0x1C12).unwrap_or_default();
        self.inputs_map = layout(&self.od, 0x1C13).unwrap_or_default();
        self.write_inputs();
    }

    /// Sets the drive's rated and max torque (0x6076, 0x6072) and its description (0x2000)
    /// to those of `axis`.
    pub fn configure_axis(&mut self, axis: &EthercatAxisConfig) {
        self.identity.rated_torque_mnm = axis.rated_torque_mnm;
        self.identity.max_torque_permille = axis.max_torque_permille;
        self.identity.configuration = axis_text(axis);
        self.od.set(0x6076, 0, &axis.rated_torque_mnm.to_le_bytes());
        self.od
            .set(0x6072, 0, &axis.max_torque_permille.to_le_bytes());
        self.od
            .set(0x2000, 0, self.identity.configuration.as_bytes());
    }

    /// Answers the PDO mapping SDOs per `mode`; [`PdoMode::Fixed`] and [`PdoMode::Refuse`] set
    /// their own mapping now ([`FIXED_RXPDO`], [`FIXED_TXPDO`]).
    pub fn set_pdo_mode(&mut self, mode: PdoMode) {
        self.pdo_mode = mode;
        if mode != PdoMode::Configurable {
            let rx: &[u32] = if mode == PdoMode::RefuseNoTorque {
                &FIXED_RXPDO_NO_TORQUE
            } else {
                &FIXED_RXPDO
            };
            for (pdo, entries) in [(0x1600u16, rx), (0x1A00, &FIXED_TXPDO[..])] {
                for (k, e) in entries.iter().enumerate() {
                    self.od.set(pdo, k as u8 + 1, &e.to_le_bytes());
                }
                for k in entries.len() + 1..=usize::from(od::MAX_PDO_ENTRIES) {
                    self.od.set(pdo, k as u8, &[0; 4]);
                }
                self.od.set(pdo, 0, &[entries.len() as u8]);
            }
        }
        self.rebuild();
    }

    /// Sets the device type 0x1000 (profile in the low word).
    pub fn set_device_type(&mut self, device_type: u32) {
        self.od.set(0x1000, 0, &device_type.to_le_bytes());
    }

    /// The CiA 402 state of the drive.
    pub fn state(&self) -> State {
        self.state
    }

    /// The AL state (bits 0-3 of AL status).
    pub fn al_state(&self) -> u8 {
        self.mem[0x0130] & 0x0F
    }

    /// An object's bytes.
    pub fn object(&self, index: u16, sub: u8) -> Option<&[u8]> {
        self.od.value(index, sub)
    }

    /// The object dictionary.
    pub fn dictionary(&self) -> &Dictionary {
        &self.od
    }

    /// The SII image.
    pub fn sii(&self) -> &[u8] {
        &self.sii
    }

    /// The drive's SYNC0, once the master started it (0x0981: cyclic operation and SYNC0
    /// active; start time 0x0990 and cycle time 0x09A0, in system time: the local time plus
    /// the offset 0x0920).
    fn sync0(&self) -> Option<Sync0> {
        if self.mem[0x0981] & 0x03 != 0x03 {
            return None;
        }
        let offset = u64::from_le_bytes(self.mem[0x0920..0x0928].try_into().unwrap());
        let start = self.sync0_start;
        let cycle = u32::from_le_bytes(self.mem[0x09A0..0x09A4].try_into().unwrap());
        let cycle1 = u32::from_le_bytes(self.mem[0x09A4..0x09A8].try_into().unwrap());
        // SYNC1 (0x0981 bit 2) fires its cycle time after each SYNC0 pulse when shorter
        // than SYNC0's.
        let sync1 = self.mem[0x0981] & 0x04 != 0 && cycle1 > 0 && cycle1 < cycle;
        (cycle > 0).then(|| Sync0 {
            first_ns: start.wrapping_sub(offset),
            cycle_ns: u64::from(cycle),
            sync1_after_ns: sync1.then_some(u64::from(cycle1)),
        })
    }

    fn before_read(&mut self, ado: usize, len: usize, now_ns: u64) {
        if ado < 0x0918 && ado + len > 0x0910 {
            let off = u64::from_le_bytes(self.mem[0x0920..0x0928].try_into().unwrap());
            let t = now_ns.wrapping_add(off);
            self.mem[0x0910..0x0918].copy_from_slice(&t.to_le_bytes());
        }
        // 0x0990 reads the next SYNC0 pulse (system time) once SYNC0 runs.
        if ado < 0x0998
            && ado + len > 0x0990
            && let Some(s) = self.sync0()
        {
            let off = u64::from_le_bytes(self.mem[0x0920..0x0928].try_into().unwrap());
            let next = s.next_after(now_ns).wrapping_add(off);
            self.mem[0x0990..0x0998].copy_from_slice(&next.to_le_bytes());
        }
    }

    /// Side effects of a master write of `[ado, ado + len)`.
    fn after_write(&mut self, ado: usize, len: usize, now_ns: u64, pos: usize, n: usize) {
        let hit = |a: usize| ado <= a && a < ado + len;
        if ado < 0x0998 && ado + len > 0x0990 {
            self.sync0_start = u64::from_le_bytes(self.mem[0x0990..0x0998].try_into().unwrap());
        }
        if hit(0x0120) {
            self.al_control();
        }
        if hit(0x0502) || hit(0x0503) {
            let ctl = get16(&self.mem, 0x0502);
            if ctl & 0x0100 != 0 {
                // The word address (0x0504; this EEPROM is under 64 k words).
                let word = get16(&self.mem, 0x0504);
                let at = usize::from(word) * 2;
                for i in 0..8 {
                    self.mem[0x0508 + i] = *self.sii.get(at + i).unwrap_or(&0xFF);
                }
            }
            // 8-byte reads supported (bit 6), idle (no busy, no error).
            put16(&mut self.mem, 0x0502, 0x0040);
        }
        if hit(0x0900) {
            let t = now_ns as u32;
            let back = 100 * (n - pos) as u32;
            self.mem[0x0900..0x0904].copy_from_slice(&t.to_le_bytes());
            let t1 = if pos + 1 < n { t + back } else { 0 };
            self.mem[0x0904..0x0908].copy_from_slice(&t1.to_le_bytes());
            self.mem[0x0918..0x0920].copy_from_slice(&now_ns.to_le_bytes());
        }
        // Writes to the system time (drift compensation) are absorbed. The mailbox is taken
        // when the master writes its last byte (ETG.1000.4 6.7.2: the SyncManager's buffer is
        // complete).
        let last = usize::from(MBX_OUT + MBX_LEN) - 1;
        if hit(last) {
            self.mailbox();
        }
    }

    /// SyncManager `n`: start address, length, control, activate.
    fn sync_manager(&self, n: usize) -> (u16, u16, u8, u8) {
        let b = 0x0800 + 8 * n;
        (
            get16(&self.mem, b),
            get16(&self.mem, b + 2),
            self.mem[b + 4],
            self.mem[b + 6],
        )
    }

    /// An AL control write: the requested transition, taken or refused (module docs).
    fn al_control(&mut self) {
        let ctl = get16(&self.mem, 0x0120);
        let requested = (ctl & 0x0F) as u8;
        let status = get16(&self.mem, 0x0130);
        let current = (status & 0x0F) as u8;
        // The error indication stays until the master acknowledges it (or asks for INIT): a
        // request without the acknowledgement is ignored.
        if status & al::ERROR != 0 && ctl & al::ERROR == 0 && requested != al::INIT {
            return;
        }
        match self.transition(current, requested) {
            Ok(()) => {
                put16(&mut self.mem, 0x0130, u16::from(requested));
                put16(&mut self.mem, 0x0134, 0);
                if requested == al::INIT {
                    // The mailbox starts again empty.
                    self.replies.clear();
                    self.coe = CoeServer::default();
                    self.mem[0x0808 + 5] &= !0x08;
                }
            }
            Err(code) => {
                put16(&mut self.mem, 0x0130, u16::from(current) | al::ERROR);
                put16(&mut self.mem, 0x0134, code);
            }
        }
    }

    /// Whether the ESC may go from `from` to `to`; the AL status code when not.
    fn transition(&mut self, from: u8, to: u8) -> Result<(), u16> {
        use al_status_code as code;
        if !matches!(to, al::INIT | al::PRE_OP | al::BOOT | al::SAFE_OP | al::OP) {
            return Err(code::UNKNOWN_STATE);
        }
        if to == al::BOOT {
            return Err(code::NO_BOOTSTRAP);
        }
        if to <= from {
            return Ok(());
        }
        match (from, to) {
            (al::INIT, al::PRE_OP) => {
                let ok = |(start, len, control, activate): (u16, u16, u8, u8), at, mode| {
                    start == at && len == MBX_LEN && control & 0x0F == mode && activate & 1 != 0
                };
                if ok(self.sync_manager(0), MBX_OUT, 0x06) && ok(self.sync_manager(1), MBX_IN, 0x02)
                {
                    Ok(())
                } else {
                    Err(code::INVALID_MAILBOX)
                }
            }
            (al::PRE_OP, al::SAFE_OP) => {
                let (Some(outputs), Some(inputs)) =
                    (layout(&self.od, 0x1C12), layout(&self.od, 0x1C13))
                else {
                    return Err(code::INVALID_OUTPUTS);
                };
                let bytes = |m: &[Mapped]| m.iter().map(|e| e.len).sum::<usize>() as u16;
                let ok = |(start, len, control, activate): (u16, u16, u8, u8), at, mode, want| {
                    if want == 0 {
                        activate & 1 == 0 || len == 0
                    } else {
                        start == at && len == want && control & 0x0F == mode && activate & 1 != 0
                    }
                };
                if !ok(self.sync_manager(2), PD_OUT, 0x04, bytes(&outputs)) {
                    return Err(code::INVALID_OUTPUTS);
                }
                if !ok(self.sync_manager(3), PD_IN, 0x00, bytes(&inputs)) {
                    return Err(code::INVALID_INPUTS);
                }
                let cycle = u32::from_le_bytes(self.mem[0x09A0..0x09A4].try_into().unwrap());
                if self.mem[0x0981] & 0x01 != 0 && cycle == 0 {
                    return Err(code::INVALID_DC_SYNC);
                }
                self.outputs_map = outputs;
                self.inputs_map = inputs;
                self.write_inputs();
                Ok(())
            }
            (al::SAFE_OP, al::OP) if self.refuse_op => Err(code::INVALID_OUTPUTS),
            (al::SAFE_OP, al::OP) => Ok(()),
            _ => Err(code::INVALID_STATE_CHANGE),
        }
    }

    /// A complete mailbox from the master in SM0: answered through the CoE server (PRE-OP and
    /// above; the SyncManager must be active).
    fn mailbox(&mut self) {
        let (_, _, _, activate) = self.sync_manager(0);
        if self.al_state() < al::PRE_OP || activate & 1 == 0 {
            return;
        }
        let m = usize::from(MBX_OUT);
        let len = usize::from(get16(&self.mem, m)).min(usize::from(MBX_LEN) - MAILBOX_HEADER);
        let ty = self.mem[m + 5] & 0x0F;
        let data = self.mem[m + MAILBOX_HEADER..m + MAILBOX_HEADER + len].to_vec();
        // The writer's mailbox is free again at once: the drive took it.
        self.mem[0x0800 + 5] &= !0x08;
        self.publish();
        let capacity = usize::from(MBX_LEN) - MAILBOX_HEADER;
        let (state, mode) = (self.al_state(), self.pdo_mode);
        let replies = self
            .coe
            .serve(&mut self.od, ty, &data, capacity, state, mode);
        // A new request supersedes the fragments of an earlier answer not yet read.
        self.replies.clear();
        self.replies.extend(replies);
        self.deliver();
    }

    /// Puts the next answer in SM1 when the master has read the last one.
    fn deliver(&mut self) {
        if self.mem[0x0808 + 5] & 0x08 != 0 {
            return;
        }
        let Some((ty, data)) = self.replies.pop_front() else {
            return;
        };
        self.mbx_counter = self.mbx_counter % 7 + 1;
        let o = usize::from(MBX_IN);
        self.mem[o..o + usize::from(MBX_LEN)].fill(0);
        put16(&mut self.mem, o, data.len() as u16);
        self.mem[o + 5] = ty | (self.mbx_counter << 4);
        self.mem[o + MAILBOX_HEADER..o + MAILBOX_HEADER + data.len()].copy_from_slice(&data);
        // SM1 status: mailbox full.
        self.mem[0x0808 + 5] |= 0x08;
    }

    fn after_read(&mut self, ado: usize, len: usize) {
        let end = usize::from(MBX_IN + MBX_LEN);
        if ado < end && ado + len >= end && self.mem[0x0808 + 5] & 0x08 != 0 {
            self.mem[0x0808 + 5] &= !0x08;
            self.deliver();
        }
    }

    /// A drive fault (e.g. over-current): Fault reaction active, then Fault, torque off.
    pub fn fault(&mut self) {
        if !self.state.is_fault() {
            self.state = State::FaultReactionActive;
            self.error_code = FAULT_ERROR_CODE;
        }
    }

    /// The drive's rated torque (0x6076), mN m.
    fn rated_torque_mnm(&self) -> u32 {
        self.od.uint(0x6076, 0) as u32
    }

    /// The drive's state into its objects: statusword, mode display, position, velocity,
    /// torque, error code and register, and the synchronisation parameters of its DC.
    fn publish(&mut self) {
        let sw = self.state.statusword() | 0x0200;
        let mode = self.od.uint(0x6060, 0) as u8;
        let sync = self.sync0();
        let od = &mut self.od;
        od.set(0x6041, 0, &sw.to_le_bytes());
        od.set(0x6061, 0, &[mode]);
        od.set(0x6064, 0, &(self.pos.round() as i32).to_le_bytes());
        od.set(0x606C, 0, &(self.vel.round() as i32).to_le_bytes());
        od.set(0x6077, 0, &self.torque.to_le_bytes());
        od.set(0x603F, 0, &self.error_code.to_le_bytes());
        // Error register: generic (bit 0) and current (bit 1) while faulted.
        od.set(0x1001, 0, &[if self.error_code != 0 { 0x03 } else { 0 }]);
        let cycle = sync.map_or(0, |s| s.cycle_ns as u32);
        let sync1 = sync.and_then(|s| s.sync1_after_ns).unwrap_or(0) as u32;
        for (index, shift) in [(0x1C32u16, 0u32), (0x1C33, sync1)] {
            od.set(index, 2, &cycle.to_le_bytes());
            od.set(index, 3, &shift.to_le_bytes());
            od.set(index, 10, &cycle.to_le_bytes());
        }
    }

    /// The drive's cycle: outputs in, state machine, motor, inputs out.
    fn drive_cycle(&mut self, t_s: f64) {
        for m in &self.outputs_map {
            let at = usize::from(PD_OUT) + m.offset;
            let bytes = &self.mem[at..at + m.len];
            self.od.set(m.index, m.sub, bytes);
        }
        let cw = self.od.uint(0x6040, 0) as u16;
        let target = self.od.uint(0x6071, 0) as u16 as i16;
        let edge = cw & 0x80 != 0 && self.last_cw & 0x80 == 0;
        if self.cw_history.last() != Some(&cw) {
            self.cw_history.push(cw);
        }
        self.max_abs_target = self.max_abs_target.max(target.saturating_abs());
        self.enable_operation_seen |= cw & 0x008F == 0x000F;
        self.last_cw = cw;
        let was_fault = self.state == State::Fault;
        self.state = drive_transition(self.state, cw, edge);
        if was_fault && !self.state.is_fault() {
            self.error_code = 0; // the fault reset cleared it
        }
        let dt = self.last_t.map_or(0.0, |l| (t_s - l).clamp(0.0, 0.05));
        self.last_t = Some(t_s);
        // The drive limits its torque to the max torque (0x6072).
        let max = (self.od.uint(0x6072, 0) as u16).min(i16::MAX as u16) as i16;
        self.target_torque = if self.state == State::OperationEnabled {
            target.clamp(-max, max)
        } else {
            0
        };
        // A drive of the robot running on SYNC0 applies the target at the next SYNC0 (cyclic
        // synchronous: `Bus::step_robot`); a drive leaving Operation enabled stops its torque
        // at once.
        let at_sync0 = self.external_motion
            && self.state == State::OperationEnabled
            && self.mem[0x0981] & 0x03 == 0x03;
        if !at_sync0 {
            self.torque = self.target_torque;
        }
        if self.state == State::QuickStopActive {
            self.vel *= 0.5; // the drive brakes by itself
        }
        if !self.external_motion {
            let acc = f64::from(self.torque) * self.accel_per_permille;
            self.pos += self.vel * dt + 0.5 * acc * dt * dt;
            self.vel += acc * dt;
        }
        self.write_inputs();
    }

    /// The drive's state into its objects, and the mapped ones into the inputs (SM3).
    fn write_inputs(&mut self) {
        self.publish();
        for m in &self.inputs_map {
            let at = usize::from(PD_IN) + m.offset;
            if let Some(v) = self.od.value(m.index, m.sub) {
                self.mem[at..at + m.len].copy_from_slice(v);
            }
        }
    }

    /// Logical datagram: maps through the active FMMUs. Returns (read, written).
    fn logical(&mut self, cmd: u8, addr: u32, data: &mut [u8]) -> (bool, bool) {
        let (mut r, mut w) = (false, false);
        let len = data.len() as u32;
        for f in 0..8 {
            let b = 0x0600 + 16 * f;
            if self.mem[b + 12] & 1 == 0 {
                continue;
            }
            let lstart = u32::from_le_bytes(self.mem[b..b + 4].try_into().unwrap());
            let flen = u32::from(get16(&self.mem, b + 4));
            let pstart = usize::from(get16(&self.mem, b + 8));
            let ty = self.mem[b + 11];
            let lo = lstart.max(addr);
            let hi = (lstart + flen).min(addr + len);
            if lo >= hi {
                continue;
            }
            for l in lo..hi {
                let d = (l - addr) as usize;
                let p = pstart + (l - lstart) as usize;
                if ty & 2 != 0 && (cmd == 11 || cmd == 12) {
                    self.mem[p] = data[d];
                    w = true;
                }
                if ty & 1 != 0 && (cmd == 10 || cmd == 12) {
                    data[d] = self.mem[p];
                    r = true;
                }
            }
        }
        (r, w)
    }
}

/// Faults the test injects (bits of [`Bus::inject`]).
pub mod inject {
    /// Drive 1 goes to Fault (its statusword's fault bit) and stays there until reset.
    pub const DRIVE1_FAULT: u32 = 1 << 0;
    /// Drive 2 ignores the process data (its working counter share is missing).
    pub const DRIVE2_NO_PDO: u32 = 1 << 1;
    /// No frame is answered (lost frames).
    pub const DROP_FRAMES: u32 = 1 << 2;
    /// The next frame is answered late (after [`LATE_REPLY_MS`](super::LATE_REPLY_MS)), then
    /// the bit clears itself: a reply that comes after its frame timed out.
    pub const LATE_REPLY: u32 = 1 << 3;
}

/// How late a [`inject::LATE_REPLY`] answer comes, ms.
pub const LATE_REPLY_MS: u64 = 50;

/// The chain of slaves and the clock.
#[derive(Debug)]
pub struct Bus {
    /// The drives, in bus order.
    pub slaves: Vec<Slave>,
    start: Instant,
    /// Frames processed.
    pub frames: u64,
    /// The frame whose answer [`Schedule::stall`] delayed, and by how much.
    pub stalled: Option<(u64, std::time::Duration)>,
    /// When that frame came (before the delay).
    pub stalled_at: Option<FaultMark>,
    /// Datagram commands seen, by command code.
    pub commands: [u64; 16],
    /// The faults injected now ([`inject`]).
    pub inject: u32,
    /// Bus positions of joints 0, 1, 2.
    positions: [usize; 3],
    /// The simulated Delta robot behind the three drives, with each axis's scale.
    robot: Option<Robot>,
    /// When the frame that first carried drive 1's injected fault was processed.
    pub drive1_fault_at: Option<FaultMark>,
    /// The first frame [`Schedule::drop_frames`] left unanswered.
    pub dropped_at: Option<FaultMark>,
    /// Frames [`Schedule::drop_frames`] left unanswered.
    pub dropped: u64,
}

/// The instant of an injection, as the emulator saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultMark {
    /// CLOCK_MONOTONIC when the frame was processed, ns (the stack's time base).
    pub monotonic_ns: u64,
    /// Its index among the frames processed.
    pub frame: u64,
}

/// A drive's SYNC0 pulses (and SYNC1's, if active), on the emulator's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Sync0 {
    /// The first pulse, ns.
    first_ns: u64,
    /// The time between two pulses, ns.
    cycle_ns: u64,
    /// SYNC1 fires this long after each SYNC0 pulse, ns.
    sync1_after_ns: Option<u64>,
}

impl Sync0 {
    /// The first pulse after `t_ns`.
    fn next_after(self, t_ns: u64) -> u64 {
        if t_ns < self.first_ns {
            self.first_ns
        } else {
            self.first_ns + ((t_ns - self.first_ns) / self.cycle_ns + 1) * self.cycle_ns
        }
    }

    /// The first input latch after `t_ns`: a SYNC1 pulse, or without SYNC1 a SYNC0 pulse.
    fn next_latch_after(self, t_ns: u64) -> u64 {
        let d = self.sync1_after_ns.unwrap_or(0);
        Sync0 {
            first_ns: self.first_ns + d,
            ..self
        }
        .next_after(t_ns)
    }
}

/// The simulated robot the drives move (`Bus::with_robot`).
#[derive(Debug)]
struct Robot {
    plant: Plant,
    scales: [AxisScale; 3],
    /// The emulator's time the robot is integrated up to, ns.
    last_ns: Option<u64>,
    /// The longest step of one integration, ns (the control period: the simulated plant's
    /// accuracy, whatever the gap between two frames).
    max_step_ns: u64,
    /// Frames since the last SYNC0.
    frames_since_sync0: u32,
    /// What the motion of the robot saw (`virtual_drive` prints it on exit).
    stats: RobotStats,
}

/// What the robot behind the drives went through: the gaps between process data frames, and
/// the time it spent held by its brakes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotStats {
    /// Process data frames that moved the robot.
    pub frames: u64,
    /// Of which came more than 1.5 control periods after the previous one.
    pub late_frames: u64,
    /// The longest gap between two process data frames, ns.
    pub longest_gap_ns: u64,
    /// Time integrated with the three drives in Operation enabled, s.
    pub moving_s: f64,
    /// Time held by the brakes (a drive not in Operation enabled), s.
    pub braked_s: f64,
    /// Input latches that frames carried (at SYNC1, or SYNC0 without it; at each frame
    /// before SYNC0 runs).
    pub latches: u64,
    /// Integration steps the plant refused (a state where the dynamics do not exist): the
    /// robot stays where it was for that step.
    pub refused_steps: u64,
    /// How long after the DC latch (SYNC1, or SYNC0 without it) whose inputs it carried each
    /// process data frame came, in buckets of 10 us (the last: 1 ms or more): the loop's phase
    /// against the drives' sampling.
    pub latch_to_frame_10us: [u32; LATCH_AGE_BUCKETS],
    /// SYNC0 instants in operation (every drive in Operation enabled) at which the drives
    /// took their outputs.
    pub outputs_taken: u64,
    /// Of which found no frame since the SYNC0 before but one (the sampling frame, which
    /// carries the torque already taken): the cycle's torque frame came after this SYNC0,
    /// and its torque acts a period later.
    pub outputs_without_torque_frame: u64,
}

/// Buckets of [`RobotStats::latch_to_frame_10us`].
pub const LATCH_AGE_BUCKETS: usize = 101;

impl Default for RobotStats {
    fn default() -> Self {
        Self {
            frames: 0,
            late_frames: 0,
            longest_gap_ns: 0,
            moving_s: 0.0,
            braked_s: 0.0,
            latches: 0,
            refused_steps: 0,
            latch_to_frame_10us: [0; LATCH_AGE_BUCKETS],
            outputs_taken: 0,
            outputs_without_torque_frame: 0,
        }
    }
}

impl RobotStats {
    /// The median time from a DC latch to the frame that carried its inputs, us (the bucket's
    /// upper edge); none before SYNC0 ran.
    pub fn latch_to_frame_p50_us(&self) -> Option<u64> {
        let n: u64 = self.latch_to_frame_10us.iter().map(|&c| u64::from(c)).sum();
        let mut seen = 0;
        for (i, &c) in self.latch_to_frame_10us.iter().enumerate() {
            seen += u64::from(c);
            if n > 0 && 2 * seen >= n {
                return Some(10 * (i as u64 + 1));
            }
        }
        None
    }
}

impl Robot {
    /// The drives latch their inputs now: the encoders (with this latch's noise) and the
    /// velocity of the robot, and the torque they apply.
    fn latch(&mut self, slaves: &mut [Slave], positions: [usize; 3]) {
        self.stats.latches += 1;
        self.plant.end_period();
        let q = self.plant.measure();
        let qd = self.plant.qd_radps();
        for i in 0..3 {
            let s = &mut slaves[positions[i]];
            s.pos = f64::from(self.scales[i].rad_to_counts(q[i]));
            s.vel = f64::from(self.scales[i].radps_to_velocity(qd[i]));
            s.write_inputs();
        }
    }

    /// Integrates `[last_ns, t_ns]` under `tau_nm` in steps of at most `max_step_ns`, or holds
    /// the robot where it is (`braked`: the brakes of drives not in Operation enabled).
    fn advance_to(&mut self, tau_nm: &Vector3<f64>, t_ns: u64, braked: bool) {
        let from = self.last_ns.unwrap_or(t_ns);
        self.last_ns = Some(t_ns.max(from));
        let mut left = t_ns.saturating_sub(from);
        if braked {
            self.stats.braked_s += left as f64 * 1e-9;
            self.plant.hold();
            return;
        }
        self.stats.moving_s += left as f64 * 1e-9;
        while left > 0 {
            let h = left.min(self.max_step_ns);
            if self.plant.advance(tau_nm, h as f64 * 1e-9).is_err() {
                self.stats.refused_steps += 1;
            }
            left -= h;
        }
    }
}

impl Bus {
    /// `n` drives.
    pub fn new(n: usize) -> Self {
        let mut slaves: Vec<Slave> = (0..n).map(|i| Slave::new(0x1000 + i as u32)).collect();
        for (i, s) in slaves.iter_mut().enumerate() {
            // DL status: port 0 (towards the master) linked and communicating; port 1 too
            // for every drive but the last (the chain goes on).
            let dl = if i + 1 < n { 0x0A30 } else { 0x0210 };
            put16(&mut s.mem, 0x0110, dl);
        }
        Self {
            slaves,
            start: Instant::now(),
            frames: 0,
            stalled: None,
            stalled_at: None,
            commands: [0; 16],
            inject: 0,
            positions: [0, 1, 2],
            robot: None,
            drive1_fault_at: None,
            dropped_at: None,
            dropped: 0,
        }
    }

    /// Three drives moving the simulated Delta robot of `cfg` (`[plant]`, at rest at the
    /// trajectory's start), scaled per `[hardware.ethercat]`: each process data exchange
    /// integrates the robot under the drives' torques since the last one.
    pub fn with_robot(cfg: &StackConfig) -> Self {
        let mut bus = Self::new(3);
        let scales = cfg.hardware.ethercat.axes.each_ref().map(AxisScale::of);
        let plant = Plant::new(cfg).expect("the simulated robot");
        // Drive i is at bus position axes[i].slave_position.
        for (i, a) in cfg.hardware.ethercat.axes.iter().enumerate() {
            let s = &mut bus.slaves[usize::from(a.slave_position)];
            s.configure_axis(a);
            s.external_motion = true;
            s.pos = f64::from(scales[i].rad_to_counts(plant.q_rad()[i]));
            s.write_inputs();
        }
        bus.positions = cfg
            .hardware
            .ethercat
            .axes
            .clone()
            .map(|a| usize::from(a.slave_position));
        bus.robot = Some(Robot {
            plant,
            scales,
            last_ns: None,
            max_step_ns: cfg.run.period_ns,
            frames_since_sync0: 0,
            stats: RobotStats::default(),
        });
        bus
    }

    /// A frame now would be the first since the last SYNC0 (false without SYNC0 or a robot).
    pub fn opens_sync0_period(&self) -> bool {
        let now_ns = self.start.elapsed().as_nanos() as u64;
        let (Some(r), Some(sync0)) = (
            self.robot.as_ref(),
            self.slaves.get(self.positions[0]).and_then(Slave::sync0),
        ) else {
            return false;
        };
        r.last_ns
            .is_some_and(|last| sync0.next_after(last) <= now_ns)
    }

    /// What the robot behind the drives went through (none without a robot).
    pub fn robot_stats(&self) -> Option<RobotStats> {
        self.robot.as_ref().map(|r| r.stats)
    }

    /// A process data frame at `now_ns`. The robot moves up to now under the torques the
    /// drives apply, or is held by its brakes while any drive is not in Operation enabled.
    /// With SYNC0 running (cyclic synchronous drives), the DC events since the last frame
    /// happen in order: at each SYNC1 (each SYNC0 without SYNC1) the drives latch their inputs,
    /// at each SYNC0 they take the target torque of the last outputs they received. This
    /// frame carries the inputs of the last latch, and its outputs apply at the next SYNC0.
    /// Without SYNC0 the inputs are latched now and the outputs apply now
    /// ([`Slave::drive_cycle`]).
    fn step_robot(&mut self, now_ns: u64, positions: [usize; 3]) {
        let Some(r) = self.robot.as_mut() else {
            return;
        };
        let gap = r.last_ns.map_or(0, |l| now_ns.saturating_sub(l));
        r.stats.frames += 1;
        r.stats.longest_gap_ns = r.stats.longest_gap_ns.max(gap);
        if r.last_ns.is_some() && 2 * gap > 3 * r.max_step_ns {
            r.stats.late_frames += 1;
        }
        let braked = positions
            .iter()
            .any(|&p| self.slaves[p].state != State::OperationEnabled);
        // Each drive's torque in N m by its own rated torque (0x6076).
        let torque_nm = |slaves: &[Slave], r: &Robot| {
            Vector3::from_fn(|i, _| {
                let d = &slaves[positions[i]];
                let scale = AxisScale {
                    rated_torque_mnm: d.rated_torque_mnm(),
                    ..r.scales[i]
                };
                scale.permille_to_nm(d.torque)
            })
        };
        // The reference drive's SYNC0 (the three run on the same system time).
        match self.slaves[positions[0]].sync0() {
            Some(sync0) => {
                // The DC events since the last frame, in order: the input latches (SYNC1, or
                // SYNC0 without it) and the outputs taken (SYNC0).
                let mut t = r.last_ns.unwrap_or(now_ns);
                loop {
                    let (out, latch) = (sync0.next_after(t), sync0.next_latch_after(t));
                    let at = out.min(latch);
                    if at > now_ns {
                        break;
                    }
                    r.advance_to(&torque_nm(&self.slaves, r), at, braked);
                    if latch == at && sync0.next_latch_after(at) > now_ns {
                        // The last latch before this frame: the inputs it carries.
                        r.latch(&mut self.slaves, positions);
                        let bucket = ((now_ns - at) / 10_000) as usize;
                        r.stats.latch_to_frame_10us[bucket.min(LATCH_AGE_BUCKETS - 1)] += 1;
                    }
                    if out == at {
                        for &p in &positions {
                            let d = &mut self.slaves[p];
                            d.torque = d.target_torque;
                        }
                        if !braked {
                            r.stats.outputs_taken += 1;
                            if r.frames_since_sync0 < 2 {
                                r.stats.outputs_without_torque_frame += 1;
                            }
                        }
                        r.frames_since_sync0 = 0;
                    }
                    t = at;
                }
                // This frame's outputs: taken at the next SYNC0.
                r.frames_since_sync0 = r.frames_since_sync0.saturating_add(1);
            }
            None => {
                r.advance_to(&torque_nm(&self.slaves, r), now_ns, braked);
                r.latch(&mut self.slaves, positions);
            }
        }
        r.advance_to(&torque_nm(&self.slaves, r), now_ns, braked);
    }

    /// Processes an EtherCAT frame (Ethernet header included) in place; false if not one.
    /// Each datagram passes every drive in bus order ([`Bus::datagram`]).
    pub fn process(&mut self, frame: &mut [u8]) -> bool {
        if frame.len() < 16 || frame[12] != 0x88 || frame[13] != 0xA4 {
            return false;
        }
        // Locally administered source: the master ignores its own frames.
        frame[6] |= 0x02;
        let now_ns = self.start.elapsed().as_nanos() as u64;
        let end = end_of(frame);
        // The robot moves up to now, the drives latched their inputs at the last SYNC0, and
        // the outputs of this frame apply from now on (`step_robot`).
        if self.robot.is_some() && frame_has_logical(frame, end) {
            self.step_robot(now_ns, self.positions);
        }
        let mut at = 16;
        while at + 12 <= end {
            match self.datagram(frame, at, now_ns) {
                Some((next, true)) => at = next,
                _ => break,
            }
        }
        self.frames += 1;
        true
    }

    /// The datagram at `at` through every drive: its data read or written, its working counter
    /// (16 bits, wrapping, as an ESC's: a frame that came with 0xFFFF panicked here, found by
    /// the `virtual_drive_frames` fuzz target) and its auto-increment or broadcast address
    /// incremented. Returns where the next one starts and whether there is one (none: a
    /// datagram longer than the frame).
    fn datagram(&mut self, frame: &mut [u8], at: usize, now_ns: u64) -> Option<(usize, bool)> {
        let d = Datagram::at(frame, at)?;
        self.commands[usize::from(d.cmd & 0x0F)] += 1;
        let mut wkc = u16::from_le_bytes([frame[d.data + d.len], frame[d.data + d.len + 1]]);
        let mut adp = d.adp;
        for pos in 0..self.slaves.len() {
            let data = &mut frame[d.data..d.data + d.len];
            wkc = wkc.wrapping_add(self.slave_datagram(pos, &d, &mut adp, data, now_ns));
        }
        if matches!(d.cmd, 1..=3 | 7..=9 | 13) {
            frame[at + 2..at + 4].copy_from_slice(&adp.to_le_bytes());
        }
        frame[d.data + d.len..d.data + d.len + 2].copy_from_slice(&wkc.to_le_bytes());
        Some((d.data + d.len + 2, d.more))
    }

    /// Drive `pos` serves datagram `d` (`adp`: its address as it passes, incremented by the
    /// auto-increment and broadcast commands); returns what it adds to the working counter.
    fn slave_datagram(
        &mut self,
        pos: usize,
        d: &Datagram,
        adp: &mut u16,
        data: &mut [u8],
        now_ns: u64,
    ) -> u16 {
        let n = self.slaves.len();
        let s = &mut self.slaves[pos];
        let (ado, len) = (d.ado, d.len);
        let ado_ok = ado + len <= MEM;
        match d.cmd {
            // Auto-increment (position) addressing: APRD/APWR/APRW, ARMW.
            1..=3 | 13 => {
                let me = *adp == 0;
                *adp = adp.wrapping_add(1);
                if !ado_ok {
                    return 0;
                }
                addressed(s, d.cmd, 13, 1, me, ado, data, now_ns, (pos, n))
            }
            // Configured (station) addressing: FPRD/FPWR/FPRW, FRMW.
            4..=6 | 14 => {
                let me = *adp == get16(&s.mem, 0x0010);
                if !ado_ok {
                    return 0;
                }
                addressed(s, d.cmd, 14, 4, me, ado, data, now_ns, (pos, n))
            }
            // Broadcast: BRD/BWR/BRW.
            7..=9 => {
                *adp = adp.wrapping_add(1);
                if !ado_ok {
                    return 0;
                }
                broadcast(s, d.cmd, ado, data, now_ns, (pos, n))
            }
            // Logical, through the FMMUs: LRD/LWR/LRW.
            10..=12 => self.logical(pos, d.cmd, d.laddr, data, now_ns),
            _ => 0,
        }
    }

    /// Drive `pos` serves a logical datagram (the process data): the injected faults first,
    /// then its FMMUs (the outputs only in OP), then its drive's cycle.
    fn logical(&mut self, pos: usize, cmd: u8, laddr: u32, data: &mut [u8], now_ns: u64) -> u16 {
        if pos == 2 && self.inject & inject::DRIVE2_NO_PDO != 0 {
            return 0;
        }
        if pos == 1 && self.inject & inject::DRIVE1_FAULT != 0 {
            if !self.slaves[pos].state.is_fault() && self.drive1_fault_at.is_none() {
                self.drive1_fault_at = Some(FaultMark {
                    monotonic_ns: delta_rt::clock::monotonic_ns(),
                    frame: self.frames,
                });
            }
            self.slaves[pos].fault();
        }
        let s = &mut self.slaves[pos];
        // An ESC takes the outputs only in OP (SAFE-OP: inputs only).
        let op = get16(&s.mem, 0x0130) & 0x0F == 8;
        let (r, w) = s.logical(if op { cmd } else { 10 }, laddr, data);
        // The drive runs its cycle on every exchange (with the outputs it holds when they
        // were not taken).
        if w || (!op && r && cmd == 12) {
            s.drive_cycle(now_ns as f64 * 1e-9);
        }
        u16::from(r) + 2 * u16::from(w && cmd == 12) + u16::from(w && cmd == 11)
    }
}

/// One datagram's header, as read from the frame.
#[derive(Debug, Clone, Copy)]
struct Datagram {
    cmd: u8,
    /// Its address field: the auto-increment or station address.
    adp: u16,
    /// Its register offset.
    ado: usize,
    /// Its logical address (the same four bytes).
    laddr: u32,
    /// Its data length, bytes.
    len: usize,
    /// Another datagram follows.
    more: bool,
    /// Where its data starts.
    data: usize,
}

impl Datagram {
    /// The datagram at `at` (none: its data and working counter do not fit in the frame).
    fn at(frame: &[u8], at: usize) -> Option<Self> {
        let lenf = u16::from_le_bytes([frame[at + 6], frame[at + 7]]);
        let d = Self {
            cmd: frame[at],
            adp: u16::from_le_bytes([frame[at + 2], frame[at + 3]]),
            ado: usize::from(u16::from_le_bytes([frame[at + 4], frame[at + 5]])),
            laddr: u32::from_le_bytes([frame[at + 2], frame[at + 3], frame[at + 4], frame[at + 5]]),
            len: usize::from(lenf & 0x07FF),
            more: lenf & 0x8000 != 0,
            data: at + 10,
        };
        (d.data + d.len + 2 <= frame.len()).then_some(d)
    }
}

/// A drive addressed by position or station (`me`: the datagram is for it): `rmw` (ARMW,
/// FRMW) read by it and written by the others; the others read, write or both by it
/// (`cmd - base`: 0 read, 1 write, 2 both). The working counter it adds.
#[allow(clippy::too_many_arguments)]
fn addressed(
    s: &mut Slave,
    cmd: u8,
    rmw: u8,
    base: u8,
    me: bool,
    ado: usize,
    data: &mut [u8],
    now_ns: u64,
    (pos, n): (usize, usize),
) -> u16 {
    let len = data.len();
    if cmd == rmw {
        if me {
            s.before_read(ado, len, now_ns);
            data.copy_from_slice(&s.mem[ado..ado + len]);
        } else {
            s.mem[ado..ado + len].copy_from_slice(data);
            s.after_write(ado, len, now_ns, pos, n);
        }
        1
    } else if me {
        rw(s, cmd - base, ado, data, now_ns, pos, n)
    } else {
        0
    }
}

/// A broadcast read (OR of every drive's data), write, or both; the working counter it adds.
fn broadcast(
    s: &mut Slave,
    cmd: u8,
    ado: usize,
    data: &mut [u8],
    now_ns: u64,
    (pos, n): (usize, usize),
) -> u16 {
    access(s, cmd - 7, Merge::Or, ado, data, now_ns, pos, n)
}

/// The end of the datagrams of an EtherCAT frame.
fn end_of(frame: &[u8]) -> usize {
    let hdr = u16::from_le_bytes([frame[14], frame[15]]);
    (16 + usize::from(hdr & 0x07FF)).min(frame.len())
}

/// Whether the frame holds a logical datagram (LRD / LWR / LRW: the process data).
fn frame_has_logical(frame: &[u8], end: usize) -> bool {
    let mut at = 16;
    while at + 12 <= end {
        if matches!(frame[at], 10..=12) {
            return true;
        }
        let lenf = u16::from_le_bytes([frame[at + 6], frame[at + 7]]);
        at += 10 + usize::from(lenf & 0x07FF) + 2;
        if lenf & 0x8000 == 0 {
            break;
        }
    }
    false
}

/// Read, write or read-write (`kind` 0, 1, 2) of a register range; the working counter's
/// increment.
fn rw(
    s: &mut Slave,
    kind: u8,
    ado: usize,
    data: &mut [u8],
    now_ns: u64,
    pos: usize,
    n: usize,
) -> u16 {
    access(s, kind, Merge::Copy, ado, data, now_ns, pos, n)
}

/// How a read puts the drive's memory into the datagram: copied (an addressed read) or OR-ed
/// into what the drives before it put there (a broadcast read).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Merge {
    Copy,
    Or,
}

/// Drive `s`'s memory at `ado` read into `data` (`kind` 0), written from it (1), or both, the
/// read of the memory as it was before the write (2); the working counter it adds (1, 1, 3).
#[allow(clippy::too_many_arguments)]
fn access(
    s: &mut Slave,
    kind: u8,
    merge: Merge,
    ado: usize,
    data: &mut [u8],
    now_ns: u64,
    pos: usize,
    n: usize,
) -> u16 {
    let len = data.len();
    let read_into = |data: &mut [u8], mem: &[u8]| match merge {
        Merge::Copy => data.copy_from_slice(mem),
        Merge::Or => data.iter_mut().zip(mem).for_each(|(d, m)| *d |= *m),
    };
    match kind {
        0 => {
            s.before_read(ado, len, now_ns);
            read_into(data, &s.mem[ado..ado + len]);
            s.after_read(ado, len);
            1
        }
        1 => {
            s.mem[ado..ado + len].copy_from_slice(data);
            s.after_write(ado, len, now_ns, pos, n);
            1
        }
        _ => {
            s.before_read(ado, len, now_ns);
            let old = s.mem[ado..ado + len].to_vec();
            s.mem[ado..ado + len].copy_from_slice(data);
            s.after_write(ado, len, now_ns, pos, n);
            read_into(data, &old);
            3
        }
    }
}

/// A raw socket bound to `interface` (EtherType 0x88A4), for the emulator's side of a veth.
pub fn raw_socket(interface: &str) -> std::io::Result<i32> {
    let proto = i32::from(0x88A4u16.to_be());
    // SAFETY: plain syscalls on our own descriptor and local structs.
    unsafe {
        let fd = libc::socket(libc::AF_PACKET, libc::SOCK_RAW, proto);
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        let name = std::ffi::CString::new(interface).unwrap();
        let ifindex = libc::if_nametoindex(name.as_ptr());
        if ifindex == 0 {
            return Err(std::io::Error::last_os_error());
        }
        let mut sll: libc::sockaddr_ll = std::mem::zeroed();
        sll.sll_family = libc::AF_PACKET as u16;
        sll.sll_protocol = 0x88A4u16.to_be();
        sll.sll_ifindex = ifindex as i32;
        if libc::bind(
            fd,
            &sll as *const _ as *const libc::sockaddr,
            std::mem::size_of::<libc::sockaddr_ll>() as u32,
        ) < 0
        {
            return Err(std::io::Error::last_os_error());
        }
        let tv = libc::timeval {
            tv_sec: 0,
            tv_usec: 100_000,
        };
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVTIMEO,
            &tv as *const _ as *const libc::c_void,
            std::mem::size_of::<libc::timeval>() as u32,
        );
        Ok(fd)
    }
}

/// Serves frames on `fd` until `stop`; returns the bus.
pub fn serve(
    fd: i32,
    bus: Bus,
    stop: &std::sync::atomic::AtomicBool,
    faults: &std::sync::atomic::AtomicU32,
) -> Bus {
    serve_with(fd, bus, stop, faults, Schedule::default())
}

/// What [`serve_with`] injects at given moments.
#[derive(Debug, Clone, Copy, Default)]
pub struct Schedule {
    /// `(after, bits)`: the faults `bits` are injected (and stay) `after` the three drives
    /// first reached Operation enabled.
    pub faults_after: Option<(std::time::Duration, u32)>,
    /// `(at, delay)`: the answer to the frame `at` comes `delay` late, once: a stall of the
    /// host, as this VM's makes them.
    pub stall: Option<(StallAt, std::time::Duration)>,
    /// `(after, count)`: from the first sampling frame `after` the three drives first reached
    /// Operation enabled, `count` frames in a row are not answered, once: frames lost on the
    /// wire, with the link up.
    pub drop_frames: Option<(std::time::Duration, u64)>,
}

/// Which frame [`Schedule::stall`] delays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StallAt {
    /// The `n`-th frame received, from 0 (start-up frames included).
    Frame(u64),
    /// The first frame this long after the three drives first reached Operation enabled that
    /// is the first since a SYNC0 (the master's sampling frame, not the one carrying the
    /// torque).
    AfterEnabled(std::time::Duration),
}

/// [`serve`], with the injections of `schedule`.
pub fn serve_with(
    fd: i32,
    mut bus: Bus,
    stop: &std::sync::atomic::AtomicBool,
    faults: &std::sync::atomic::AtomicU32,
    schedule: Schedule,
) -> Bus {
    let mut buf = vec![0u8; 2048];
    let mut enabled_at: Option<Instant> = None;
    let mut received: u64 = 0;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if enabled_at.is_none()
            && bus
                .slaves
                .iter()
                .all(|s| s.state() == State::OperationEnabled)
        {
            enabled_at = Some(Instant::now());
        }
        if let Some((after, bits)) = schedule.faults_after
            && enabled_at.is_some_and(|t| t.elapsed() >= after)
        {
            faults.fetch_or(bits, std::sync::atomic::Ordering::Relaxed);
        }
        // SAFETY: buf is ours and large enough.
        let n = unsafe { libc::recv(fd, buf.as_mut_ptr() as *mut libc::c_void, buf.len(), 0) };
        if n <= 0 {
            continue;
        }
        let frame = &mut buf[..n as usize];
        if frame[6] & 0x02 != 0 {
            continue; // our own answer
        }
        bus.inject = faults.load(std::sync::atomic::Ordering::Relaxed);
        if bus.inject & inject::DROP_FRAMES != 0 {
            continue;
        }
        if bus.inject & inject::LATE_REPLY != 0 {
            faults.fetch_and(!inject::LATE_REPLY, std::sync::atomic::Ordering::Relaxed);
            std::thread::sleep(std::time::Duration::from_millis(LATE_REPLY_MS));
        }
        if let Some((at, delay)) = schedule.stall
            && bus.stalled.is_none()
        {
            let due = match at {
                StallAt::Frame(n) => received == n,
                StallAt::AfterEnabled(after) => {
                    enabled_at.is_some_and(|t| t.elapsed() >= after) && bus.opens_sync0_period()
                }
            };
            if due {
                bus.stalled_at = Some(FaultMark {
                    monotonic_ns: delta_rt::clock::monotonic_ns(),
                    frame: received,
                });
                std::thread::sleep(delay);
                bus.stalled = Some((received, delay));
            }
        }
        if let Some((after, count)) = schedule.drop_frames
            && bus.dropped < count
            && (bus.dropped > 0
                || enabled_at.is_some_and(|t| t.elapsed() >= after) && bus.opens_sync0_period())
        {
            bus.dropped_at.get_or_insert(FaultMark {
                monotonic_ns: delta_rt::clock::monotonic_ns(),
                frame: received,
            });
            bus.dropped += 1;
            received += 1;
            continue;
        }
        received += 1;
        if bus.process(frame) {
            // SAFETY: as above.
            unsafe { libc::send(fd, frame.as_ptr() as *const libc::c_void, frame.len(), 0) };
        }
    }
    bus
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    /// The robot behind the three drives, without encoder noise (so that a plant integrated
    /// alongside it gives the same angles).
    fn sut() -> (Bus, StackConfig) {
        let mut cfg = StackConfig::default();
        cfg.plant.noise_std_rad = 0.0;
        (Bus::with_robot(&cfg), cfg)
    }

    fn enable(bus: &mut Bus, target_permille: i16) {
        for s in &mut bus.slaves {
            s.state = State::OperationEnabled;
            s.target_torque = target_permille;
            s.torque = target_permille;
        }
    }

    /// SYNC0 every period from `first_ns` (system time offset 0: local time).
    fn start_sync0(bus: &mut Bus, first_ns: u64) {
        for s in &mut bus.slaves {
            s.mem[0x0981] = 0x03;
            s.mem[0x0990..0x0998].copy_from_slice(&first_ns.to_le_bytes());
            s.sync0_start = first_ns;
            s.mem[0x09A0..0x09A4].copy_from_slice(&(P as u32).to_le_bytes());
        }
    }

    /// And SYNC1 `after_ns` after each SYNC0.
    fn start_sync1(bus: &mut Bus, after_ns: u32) {
        for s in &mut bus.slaves {
            s.mem[0x0981] |= 0x04;
            s.mem[0x09A4..0x09A8].copy_from_slice(&after_ns.to_le_bytes());
        }
    }

    fn q(bus: &Bus) -> Vector3<f64> {
        bus.robot.as_ref().expect("robot").plant.q_rad()
    }

    /// The position input of drive `i`, counts.
    fn input_counts(bus: &Bus, i: usize) -> i32 {
        let at = usize::from(PD_IN) + 2;
        i32::from_le_bytes(bus.slaves[i].mem[at..at + 4].try_into().unwrap())
    }

    fn scale(cfg: &StackConfig, i: usize) -> AxisScale {
        AxisScale::of(&cfg.hardware.ethercat.axes[i])
    }

    #[test]
    fn when_a_drive_is_not_enabled_expect_the_brakes_hold_the_robot_where_it_is() {
        let (mut bus, _) = sut();
        let q0 = q(&bus);
        bus.step_robot(0, [0, 1, 2]);
        bus.step_robot(100 * P, [0, 1, 2]);
        assert_eq!(q(&bus), q0, "held: 100 ms without torque moved it");
        let stats = bus.robot_stats().expect("stats");
        assert!((stats.braked_s - 0.1).abs() < 1e-9, "{stats:?}");
        // Enabled with zero torque, gravity moves it over the same time.
        enable(&mut bus, 0);
        bus.step_robot(200 * P, [0, 1, 2]);
        assert!((q(&bus) - q0).norm() > 1e-3, "enabled: it should fall");
    }

    #[test]
    fn when_frames_stop_for_10_ms_expect_the_robot_to_move_through_the_whole_gap() {
        let (mut bus, cfg) = sut();
        enable(&mut bus, 100);
        let tau = Vector3::from_fn(|i, _| scale(&cfg, i).permille_to_nm(100));
        let mut reference = Plant::new(&cfg).expect("plant");
        bus.step_robot(0, [0, 1, 2]);
        bus.step_robot(10 * P, [0, 1, 2]);
        // The control period's steps, ten of them: the same integration as the simulation's.
        for _ in 0..10 {
            reference.advance(&tau, 1e-3).expect("advance");
        }
        assert_eq!(q(&bus), reference.q_rad());
        assert_eq!(bus.robot_stats().expect("stats").longest_gap_ns, 10 * P);
    }

    /// An ESC's 0x0990 reads the next SYNC0 pulse once SYNC0 runs (the driver refuses a drive
    /// whose pulses do not advance); before, what the master wrote.
    #[test]
    fn when_sync0_runs_expect_0x0990_to_read_the_next_pulse() {
        let (mut bus, _) = sut();
        let s = &mut bus.slaves[0];
        let read = |s: &mut Slave, t_ns: u64| {
            s.before_read(0x0990, 8, t_ns);
            u64::from_le_bytes(s.mem[0x0990..0x0998].try_into().unwrap())
        };
        s.mem[0x0990..0x0998].copy_from_slice(&(5 * P).to_le_bytes());
        s.after_write(0x0990, 8, 0, 0, 3);
        s.mem[0x09A0..0x09A4].copy_from_slice(&(P as u32).to_le_bytes());
        assert_eq!(read(s, 7 * P), 5 * P, "SYNC0 not active: as written");
        s.mem[0x0981] = 0x03;
        assert_eq!(read(s, P), 5 * P);
        let (a, b) = (read(s, 7 * P + 1), read(s, 9 * P + 1));
        assert_eq!((a, b), (8 * P, 10 * P));
        // The pulses follow the start written, not the last value read.
        assert_eq!(read(s, 5 * P + 1), 6 * P);
    }

    #[test]
    fn with_sync0_expect_the_inputs_of_the_last_sync0_and_the_target_applied_at_the_next() {
        let (mut bus, cfg) = sut();
        enable(&mut bus, 0);
        start_sync0(&mut bus, P);
        let mut reference = Plant::new(&cfg).expect("plant");
        // A frame at 0.5 ms: no SYNC0 yet. It brings a target of 200 per mille.
        bus.step_robot(P / 2, [0, 1, 2]);
        for s in &mut bus.slaves {
            s.target_torque = 200;
        }
        // The next frame, at 1.3 ms: the inputs are those of the SYNC0 at 1 ms, when the
        // robot had moved 0.5 ms under zero torque; the 200 per mille act from 1 ms on.
        bus.step_robot(1_300_000, [0, 1, 2]);
        reference
            .advance(&Vector3::zeros(), 0.5e-3)
            .expect("advance");
        for i in 0..3 {
            let want = scale(&cfg, i).rad_to_counts(reference.measure()[i]);
            assert_eq!(
                input_counts(&bus, i),
                want,
                "drive {i}: not the 1 ms inputs"
            );
            assert_eq!(bus.slaves[i].torque, 200, "applied at the SYNC0");
        }
        let tau = Vector3::from_fn(|i, _| scale(&cfg, i).permille_to_nm(200));
        reference.advance(&tau, 0.3e-3).expect("advance");
        assert_eq!(q(&bus), reference.q_rad());
        let stats = bus.robot_stats().expect("stats");
        assert_eq!(stats.latch_to_frame_p50_us(), Some(310), "{stats:?}");
        // A frame in the same period reads the same inputs again.
        let before = input_counts(&bus, 0);
        bus.step_robot(1_600_000, [0, 1, 2]);
        assert_eq!(input_counts(&bus, 0), before);
        assert_eq!(bus.robot_stats().expect("stats").latches, stats.latches);
    }

    #[test]
    fn with_sync1_expect_the_inputs_of_the_last_sync1_and_the_target_applied_at_sync0() {
        let (mut bus, cfg) = sut();
        enable(&mut bus, 0);
        // SYNC0 (outputs) at 1.4, 2.4 ms...; SYNC1 (inputs) 550 us after each: 1.95, 2.95 ms.
        start_sync0(&mut bus, 1_400_000);
        start_sync1(&mut bus, 550_000);
        let mut reference = Plant::new(&cfg).expect("plant");
        bus.step_robot(P, [0, 1, 2]);
        for s in &mut bus.slaves {
            s.target_torque = 200;
        }
        // A frame at 2.0 ms: the inputs latched at 1.95 ms; the target acts from 1.4 ms.
        bus.step_robot(2 * P, [0, 1, 2]);
        let tau = Vector3::from_fn(|i, _| scale(&cfg, i).permille_to_nm(200));
        reference
            .advance(&Vector3::zeros(), 0.4e-3)
            .expect("advance");
        reference.advance(&tau, 0.55e-3).expect("advance");
        for i in 0..3 {
            let want = scale(&cfg, i).rad_to_counts(reference.measure()[i]);
            assert_eq!(
                input_counts(&bus, i),
                want,
                "drive {i}: not the 1.95 ms inputs"
            );
            assert_eq!(bus.slaves[i].torque, 200);
        }
        reference.advance(&tau, 0.05e-3).expect("advance");
        assert_eq!(q(&bus), reference.q_rad());
        let stats = bus.robot_stats().expect("stats");
        assert_eq!(stats.latches, 1, "one latch (1.95 ms) between the frames");
        assert_eq!(stats.latch_to_frame_p50_us(), Some(60), "{stats:?}");
    }

    #[test]
    fn when_a_torque_frame_misses_its_sync0_expect_it_counted() {
        let (mut bus, _) = sut();
        enable(&mut bus, 0);
        // SYNC0 (outputs) 400 us after each sampling instant k ms, SYNC1 (inputs) 50 us before.
        start_sync0(&mut bus, 400_000);
        start_sync1(&mut bus, 550_000);
        for k in 1..=4u64 {
            // The sampling frame just after the latch, the torque frame 100 us after t_k
            // (in period 3: 500 us after, past its SYNC0).
            bus.step_robot(k * P + 15_000, [0, 1, 2]);
            let torque_at = if k == 3 { 500_000 } else { 100_000 };
            bus.step_robot(k * P + torque_at, [0, 1, 2]);
        }
        bus.step_robot(5 * P + 15_000, [0, 1, 2]);
        let stats = bus.robot_stats().expect("stats");
        // SYNC0s at 1.4, 2.4, 3.4, 4.4 ms: since 2.4 ms, the one at 3.4 saw only period 3's
        // sampling frame (its torque frame came at 3.5 ms).
        assert_eq!(stats.outputs_taken, 4, "{stats:?}");
        assert_eq!(stats.outputs_without_torque_frame, 1, "{stats:?}");
    }

    /// A master's register accesses, through the datagram path ([`rw`]).
    fn write(s: &mut Slave, ado: u16, bytes: &[u8]) {
        let mut d = bytes.to_vec();
        rw(s, 1, usize::from(ado), &mut d, 0, 0, 1);
    }

    fn read(s: &mut Slave, ado: u16, len: usize) -> Vec<u8> {
        let mut d = vec![0; len];
        rw(s, 0, usize::from(ado), &mut d, 0, 0, 1);
        d
    }

    fn al_status(s: &mut Slave) -> (u16, u16) {
        let r = read(s, 0x0130, 6);
        (get16(&r, 0), get16(&r, 4))
    }

    /// SyncManager `n` := start, length, control, enabled.
    fn program_sm(s: &mut Slave, n: u16, start: u16, len: u16, control: u8) {
        let mut b = start.to_le_bytes().to_vec();
        b.extend_from_slice(&len.to_le_bytes());
        b.extend_from_slice(&[control, 0, 1, 0]);
        write(s, 0x0800 + 8 * n, &b);
    }

    fn request_state(s: &mut Slave, state: u16) {
        write(s, 0x0120, &state.to_le_bytes());
    }

    /// The mailbox SyncManagers as the SII says, then PRE-OP.
    fn to_preop(s: &mut Slave) {
        program_sm(s, 0, MBX_OUT, MBX_LEN, 0x26);
        program_sm(s, 1, MBX_IN, MBX_LEN, 0x22);
        request_state(s, 2);
        assert_eq!(al_status(s), (2, 0));
    }

    /// A mailbox of type CoE holding `data` into SM0; the answer from SM1 (none if empty).
    fn mailbox(s: &mut Slave, data: &[u8]) -> Option<Vec<u8>> {
        let mut m = vec![0u8; usize::from(MBX_LEN)];
        put16(&mut m, 0, data.len() as u16);
        m[5] = 0x03 | (1 << 4);
        m[6..6 + data.len()].copy_from_slice(data);
        write(s, MBX_OUT, &m);
        read_mailbox(s)
    }

    fn read_mailbox(s: &mut Slave) -> Option<Vec<u8>> {
        if read(s, 0x080D, 1)[0] & 0x08 == 0 {
            return None;
        }
        let m = read(s, MBX_IN, usize::from(MBX_LEN));
        let len = usize::from(get16(&m, 0));
        Some(m[6..6 + len].to_vec())
    }

    fn sdo_upload(s: &mut Slave, index: u16, sub: u8) -> Vec<u8> {
        let mut d = vec![0x00, 0x20, 0x40];
        d.extend_from_slice(&index.to_le_bytes());
        d.extend_from_slice(&[sub, 0, 0, 0, 0]);
        mailbox(s, &d).expect("an answer")
    }

    #[test]
    fn when_a_transition_skips_a_state_expect_the_error_flag_and_0x0011_until_acknowledged() {
        let mut sut = Slave::new(1);
        to_preop(&mut sut);
        request_state(&mut sut, 8);
        assert_eq!(
            al_status(&mut sut),
            (0x12, 0x0011),
            "PRE-OP with the error flag"
        );
        // Without the acknowledgement a request is ignored; INIT is not.
        request_state(&mut sut, 4);
        assert_eq!(al_status(&mut sut), (0x12, 0x0011));
        request_state(&mut sut, 0x12);
        assert_eq!(al_status(&mut sut), (2, 0), "acknowledged");
        request_state(&mut sut, 3);
        assert_eq!(al_status(&mut sut), (0x12, 0x0013), "no bootstrap");
        request_state(&mut sut, 1);
        assert_eq!(al_status(&mut sut), (1, 0), "INIT clears it");
        request_state(&mut sut, 5);
        assert_eq!(al_status(&mut sut), (0x11, 0x0012), "an unknown state");
    }

    #[test]
    fn when_the_mailbox_syncmanagers_are_not_the_siis_expect_pre_op_refused_with_0x0016() {
        let mut sut = Slave::new(1);
        program_sm(&mut sut, 0, MBX_OUT, 64, 0x26);
        program_sm(&mut sut, 1, MBX_IN, MBX_LEN, 0x22);
        request_state(&mut sut, 2);
        assert_eq!(al_status(&mut sut), (0x11, 0x0016));
        // In INIT the mailbox is not served.
        assert_eq!(
            mailbox(&mut sut, &[0x00, 0x20, 0x40, 0, 0x10, 0, 0, 0, 0, 0]),
            None
        );
    }

    #[test]
    fn when_the_process_data_syncmanagers_do_not_match_the_mapping_expect_0x001d_or_0x001e() {
        let mut sut = Slave::new(1);
        to_preop(&mut sut);
        // The default mapping: 5 output and 14 input bytes.
        program_sm(&mut sut, 2, PD_OUT, 4, 0x64);
        program_sm(&mut sut, 3, PD_IN, 14, 0x20);
        request_state(&mut sut, 4);
        assert_eq!(al_status(&mut sut), (0x12, 0x001D));
        program_sm(&mut sut, 2, PD_OUT, 5, 0x64);
        program_sm(&mut sut, 3, PD_IN, 12, 0x20);
        request_state(&mut sut, 0x14);
        assert_eq!(al_status(&mut sut), (0x12, 0x001E));
        program_sm(&mut sut, 3, PD_IN, 14, 0x20);
        // SYNC0 activated without a cycle time.
        write(&mut sut, 0x0981, &[0x03]);
        request_state(&mut sut, 0x14);
        assert_eq!(al_status(&mut sut), (0x12, 0x0030));
        write(&mut sut, 0x0981, &[0x00]);
        request_state(&mut sut, 0x14);
        assert_eq!(al_status(&mut sut), (4, 0));
        request_state(&mut sut, 8);
        assert_eq!(al_status(&mut sut), (8, 0));
    }

    #[test]
    fn when_sdo_answers_span_several_mailboxes_expect_each_after_the_last_was_read() {
        let mut sut = Slave::new(1);
        to_preop(&mut sut);
        let r = sdo_upload(&mut sut, 0x6041, 0);
        assert_eq!(r[2], 0x4B, "2 bytes, expedited");
        // The segmented upload of 0x2000 through SM0 / SM1.
        let r = sdo_upload(&mut sut, 0x2000, 0);
        let size = coe_le32(&r, 6) as usize;
        assert!(size > usize::from(MBX_LEN), "{size}");
        let mut got = Vec::new();
        let mut toggle = 0;
        loop {
            let seg = mailbox(
                &mut sut,
                &[0x00, 0x20, 0x60 | toggle, 0, 0x20, 0, 0, 0, 0, 0],
            )
            .expect("a segment");
            let unused = usize::from((seg[2] >> 1) & 7);
            got.extend_from_slice(&seg[3..seg.len() - unused]);
            if seg[2] & 1 != 0 {
                break;
            }
            toggle ^= 0x10;
        }
        assert_eq!(got.len(), size);
        assert_eq!(Some(&got[..]), sut.object(0x2000, 0));
        // Nothing more waits in SM1.
        assert_eq!(read_mailbox(&mut sut), None);
    }

    fn coe_le32(b: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }

    /// The categories of an SII image: (type, data) each, to the end marker.
    fn categories(sii: &[u8]) -> Vec<(u16, Vec<u8>)> {
        let mut out = Vec::new();
        let mut at = 0x80;
        loop {
            let ty = get16(sii, at);
            if ty == 0xFFFF {
                return out;
            }
            let len = usize::from(get16(sii, at + 2)) * 2;
            out.push((ty, sii[at + 4..at + 4 + len].to_vec()));
            at += 4 + len;
        }
    }

    #[test]
    fn when_the_sii_is_read_expect_its_crc_identity_and_every_category_a_master_uses() {
        let sut = Slave::new(0x1234);
        let sii = sut.sii();
        assert_eq!(
            u16::from(sii::crc8(&sii[..14])),
            get16(sii, 14),
            "word 7: CRC"
        );
        assert_eq!(get16(sii, 0x1C), 0x1234, "serial");
        let size_bytes = (usize::from(get16(sii, 0x7C)) + 1) * 128;
        assert_eq!(size_bytes, sii.len(), "word 0x3E: the size");
        let cats = categories(sii);
        let types: Vec<u16> = cats.iter().map(|(t, _)| *t).collect();
        assert_eq!(types, [10, 30, 40, 41, 50, 51, 60]);
        let general = &cats[1].1;
        assert_eq!(
            general[5], 0x2F,
            "CoE: SDO, info, PDO assign and config, complete access"
        );
        // The SyncManagers' default lengths are the default mapping's sizes.
        let sms = &cats[3].1;
        assert_eq!(get16(sms, 16 + 2), 5);
        assert_eq!(get16(sms, 24 + 2), 14);
        // TxPDO 0x1A00, 5 entries, SM3; its first entry the statusword, 16 bits.
        let tx = &cats[4].1;
        assert_eq!((get16(tx, 0), tx[2], tx[3]), (0x1A00, 5, 3));
        assert_eq!((get16(tx, 8), tx[10], tx[13]), (0x6041, 0, 16));
        let mut refusing = Slave::new(1);
        refusing.set_pdo_mode(PdoMode::Refuse);
        let cats = categories(refusing.sii());
        assert_eq!(
            cats[1].1[5], 0x23,
            "no PDO assignment nor configuration claimed"
        );
        assert_eq!(cats[4].1[2], 3, "the fixed TxPDO: 3 entries");
    }

    #[test]
    fn when_the_mapping_changes_expect_the_inputs_where_it_puts_them() {
        let mut sut = Slave::new(1);
        to_preop(&mut sut);
        // TxPDO := position, statusword (through the SDO server, as a master does).
        for (sub, v) in [(0u8, 0u32), (1, 0x6064_0020), (2, 0x6041_0010), (0, 2)] {
            let mut d = vec![0x00, 0x20];
            let n = if sub == 0 { 1 } else { 4 };
            d.push(0x23 | (((4 - n) as u8) << 2));
            d.extend_from_slice(&0x1A00u16.to_le_bytes());
            d.push(sub);
            d.extend_from_slice(&v.to_le_bytes());
            let r = mailbox(&mut sut, &d).expect("answer");
            assert_eq!(r[2], 0x60, "{sub}: {r:02x?}");
        }
        program_sm(&mut sut, 2, PD_OUT, 5, 0x64);
        program_sm(&mut sut, 3, PD_IN, 6, 0x20);
        request_state(&mut sut, 4);
        assert_eq!(al_status(&mut sut), (4, 0));
        sut.pos = 1234.0;
        sut.write_inputs();
        let inputs = read(&mut sut, PD_IN, 6);
        assert_eq!(coe_le32(&inputs, 0), 1234, "position first");
        assert_eq!(get16(&inputs, 4), 0x0240, "then the statusword");
    }

    #[test]
    fn when_the_target_exceeds_the_max_torque_expect_the_drive_to_limit_it() {
        let mut sut = Slave::new(1);
        sut.state = State::OperationEnabled;
        sut.od.set(0x6072, 0, &100u16.to_le_bytes());
        let o = usize::from(PD_OUT);
        put16(&mut sut.mem, o, 0x000F);
        put16(&mut sut.mem, o + 2, (-500i16) as u16);
        sut.drive_cycle(0.0);
        assert_eq!(sut.torque, -100);
        assert_eq!(sut.max_abs_target, 500, "what the master sent");
    }

    #[test]
    fn when_the_drive_faults_expect_its_error_code_until_the_fault_is_reset() {
        let mut sut = Slave::new(1);
        sut.fault();
        sut.drive_cycle(0.0);
        assert_eq!(sut.state(), State::Fault);
        assert_eq!(
            sut.object(0x603F, 0),
            Some(&FAULT_ERROR_CODE.to_le_bytes()[..])
        );
        assert_eq!(sut.object(0x1001, 0), Some(&[0x03][..]));
        assert_eq!(
            get16(&sut.mem, usize::from(PD_IN) + 12),
            FAULT_ERROR_CODE,
            "mapped"
        );
        put16(&mut sut.mem, usize::from(PD_OUT), 0x0080);
        sut.drive_cycle(0.001);
        assert_eq!(sut.state(), State::SwitchOnDisabled);
        assert_eq!(sut.object(0x603F, 0), Some(&[0, 0][..]));
    }
}
