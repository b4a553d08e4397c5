//! `[hardware]`: which plant the plant process drives, and `[hardware.ethercat]`, the EtherCAT
//! drives (issue 14; docs/ETHERCAT.md).
//!
//! ```toml
//! [hardware]
//! plant = "ethercat"            # "sim" (default): the simulated robot
//! [hardware.ethercat]
//! interface = "enp2s0"
//! frame_timeout_us = 500        # the cycle's frame deadline: later, a missed cycle
//! frame_retries = 2             # start-up: resends of a frame before the start fails
//! startup_frame_timeout_ms = 100 # the start-up's frame deadline (discovery, SDOs)
//! input_latch_lead_us = 50      # SYNC1: the drives latch their inputs this long before t_k
//! output_shift_us = 400         # SYNC0: they apply the target torque this long after t_k
//! sync_mode = "auto"            # or "sync0-sync1", "sync0", "sm" (by the drives' SII: auto)
//! rated_torque_tolerance_permille = 10 # 0x6076 read from the drive vs rated_torque_mnm
//! start_margin_ms = 4000        # T0 this long after the start: the bus is opened before
//! [[hardware.ethercat.axes]]    # three of them, joint 0, 1, 2 in order
//! slave_position = 0            # position of the drive on the bus, 0-based
//! counts_per_rev = 1048576      # encoder counts per motor revolution
//! gear_ratio = 10.0             # motor revolutions per joint revolution
//! direction = 1                 # +1 or -1
//! zero_offset_rad = 0.0         # joint angle at zero counts
//! rated_torque_mnm = 2390       # the motor's rated torque, mN m: checked against 0x6076
//! write_rated_torque = false    # true: written to 0x6076 instead (commissioning only)
//! max_torque_permille = 1000    # the drive's torque limit, per mille of rated
//! torque_limit_object = "auto"  # 0x6072 if present, else 0x60E0/0x60E1, else none
//! ```

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// Longest interface name Linux accepts (`IFNAMSIZ` - 1).
pub const MAX_INTERFACE_NAME: usize = 15;

/// ethercrab's EtherCAT time (`ethercrab::std::ethercat_now`) is `CLOCK_MONOTONIC` minus
/// this, ns; the DC reference clock is set to it at start-up.
pub const ETHERCRAB_EPOCH_OFFSET_NS: u64 = 946_684_800;

/// The first instant at or after `t0_ns` (monotonic) that is a SYNC0 instant: ethercrab starts
/// SYNC0 at a whole multiple of the period in EtherCAT time, so SYNC0 fires at monotonic
/// times `n period + ETHERCRAB_EPOCH_OFFSET_NS` (while the reference clock tracks the
/// master's; drift is measured, not corrected, docs/ETHERCAT.md).
pub fn ethercat_aligned_t0(t0_ns: u64, period_ns: u64) -> u64 {
    let period_ns = period_ns.max(1);
    let e = t0_ns.saturating_sub(ETHERCRAB_EPOCH_OFFSET_NS);
    e.div_ceil(period_ns) * period_ns + ETHERCRAB_EPOCH_OFFSET_NS
}

/// Which plant the plant process drives.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantKind {
    /// The simulated robot (`plant_sim::SimHardware`).
    #[default]
    Sim,
    /// CiA 402 drives on EtherCAT (`[hardware.ethercat]`); realtime clock only.
    Ethercat,
}

impl PlantKind {
    /// The name in the configuration.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Ethercat => "ethercat",
        }
    }
}

/// `[hardware]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HardwareConfig {
    /// The plant: `sim` or `ethercat`.
    pub plant: PlantKind,
    /// The EtherCAT drives (used when `plant = "ethercat"`).
    pub ethercat: EthercatConfig,
}

/// Which object of the drive takes the torque limit (`hardware.ethercat.axes[i].
/// torque_limit_object`). CiA 402 makes max torque 0x6072 optional; drives limit torque by
/// it, by the positive and negative torque limits 0x60E0 / 0x60E1, or by a vendor object.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum TorqueLimitObject {
    /// 0x6072 if the drive has it, else 0x60E0 and 0x60E1 if it has both, else none (a
    /// start-up warning says what limits the torque then).
    #[default]
    #[serde(rename = "auto")]
    Auto,
    /// Max torque 0x6072 (refused at start when the drive lacks it).
    #[serde(rename = "0x6072")]
    MaxTorque,
    /// Positive and negative torque limit 0x60E0 and 0x60E1 (refused when it lacks one).
    #[serde(rename = "0x60e0")]
    TorqueLimits,
    /// None written: the gate (`safety.torque_limit_nm`) and the plant's clamp
    /// (`max_torque_permille`, applied by the driver to every command) limit the torque.
    #[serde(rename = "none")]
    None,
}

impl TorqueLimitObject {
    /// The name in the configuration.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::MaxTorque => "0x6072",
            Self::TorqueLimits => "0x60e0",
            Self::None => "none",
        }
    }
}

/// How the drives are synchronised (`hardware.ethercat.sync_mode`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SyncMode {
    /// The best mode every drive's SII (its DC op modes, ETG.2010 category 60) and ESC
    /// support: SYNC0 and SYNC1, else SYNC0 only, else SM-synchronous.
    #[default]
    Auto,
    /// DC: the drives take the outputs at SYNC0 (`output_shift_us` after each sampling
    /// instant) and latch their inputs at SYNC1 (`input_latch_lead_us` before the next).
    Sync0Sync1,
    /// DC, SYNC0 only: the drives take the outputs and latch the inputs at SYNC0,
    /// `input_latch_lead_us` before each sampling instant (a torque acts at the next SYNC0).
    Sync0,
    /// No DC events (free run): the drives take the outputs and latch the inputs as each
    /// frame passes (SyncManager-synchronous).
    Sm,
}

impl SyncMode {
    /// The name in the configuration.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Sync0Sync1 => "sync0-sync1",
            Self::Sync0 => "sync0",
            Self::Sm => "sm",
        }
    }
}

/// One joint's drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EthercatAxisConfig {
    /// Position of the drive on the bus (0 = the first after the master).
    pub slave_position: u16,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// Motor revolutions per joint revolution.
    pub gear_ratio: f64,
    /// +1 or -1: the sign of joint motion per positive count (and of torque).
    pub direction: i8,
    /// Joint angle at zero counts, rad.
    pub zero_offset_rad: f64,
    /// The motor's rated torque, mN m: the unit of the drive's torques (per mille of it). Read
    /// from the drive's 0x6076 at start and compared: a difference beyond
    /// `hardware.ethercat.rated_torque_tolerance_permille` refuses the start, naming both.
    pub rated_torque_mnm: u32,
    /// Write `rated_torque_mnm` to 0x6076 instead of checking it (motor data the drive
    /// reports, often read only or set from the nameplate at commissioning: never written
    /// unless asked).
    pub write_rated_torque: bool,
    /// The drive's torque limit, per mille of rated: written to `torque_limit_object`, and
    /// the driver's own clamp of every command.
    pub max_torque_permille: u16,
    /// Where the drive takes the torque limit (auto: 0x6072, else 0x60E0/0x60E1, else none).
    pub torque_limit_object: TorqueLimitObject,
}

impl Default for EthercatAxisConfig {
    fn default() -> Self {
        Self {
            slave_position: 0,
            counts_per_rev: 1 << 20,
            gear_ratio: 10.0,
            direction: 1,
            zero_offset_rad: 0.0,
            rated_torque_mnm: 2390,
            write_rated_torque: false,
            max_torque_permille: 1000,
            torque_limit_object: TorqueLimitObject::Auto,
        }
    }
}

impl EthercatAxisConfig {
    /// The largest joint torque the drive applies, N m.
    pub fn max_joint_torque_nm(&self) -> f64 {
        f64::from(self.max_torque_permille)
            * f64::from(self.rated_torque_mnm)
            * 1e-6
            * self.gear_ratio
    }

    fn validate(&self, i: usize) -> Result<(), ConfigError> {
        let key = |k: &str| format!("hardware.ethercat.axes[{i}].{k}");
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.counts_per_rev == 0 {
            return bad(format!("{} must be at least 1", key("counts_per_rev")));
        }
        if !(self.gear_ratio.is_finite() && self.gear_ratio > 0.0 && self.gear_ratio <= 1e4) {
            return bad(format!(
                "{} must be a finite number in (0, 10000], got {}",
                key("gear_ratio"),
                self.gear_ratio
            ));
        }
        if self.direction != 1 && self.direction != -1 {
            return bad(format!(
                "{} must be 1 or -1, got {}",
                key("direction"),
                self.direction
            ));
        }
        if !(self.zero_offset_rad.is_finite() && self.zero_offset_rad.abs() <= 2.0 * 3.2) {
            return bad(format!(
                "{} must be finite, within +-2 pi, got {}",
                key("zero_offset_rad"),
                self.zero_offset_rad
            ));
        }
        if self.rated_torque_mnm == 0 {
            return bad(format!("{} must be at least 1", key("rated_torque_mnm")));
        }
        if !(1..=i16::MAX as u16).contains(&self.max_torque_permille) {
            return bad(format!(
                "{} must be 1 to 32767, got {}",
                key("max_torque_permille"),
                self.max_torque_permille
            ));
        }
        Ok(())
    }
}

/// Longest lead of the drives' input latch before the loop's sampling instants
/// (`hardware.ethercat.input_latch_lead_us`), us.
pub const MAX_INPUT_LATCH_LEAD_US: u64 = 400;

/// Shortest cyclic frame deadline (`hardware.ethercat.frame_timeout_us`), us.
pub const MIN_FRAME_TIMEOUT_US: u64 = 20;
/// Longest cyclic frame deadline, us (it must also be less than the period: a frame waited
/// for longer would take the next period's sampling instant).
pub const MAX_FRAME_TIMEOUT_US: u64 = 100_000;

/// Most resends of a lost EtherCAT frame at start-up (`hardware.ethercat.frame_retries`).
pub const MAX_FRAME_RETRIES: u8 = 10;

/// `[hardware.ethercat]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EthercatConfig {
    /// The network interface of the bus (`supervisor run --ethercat-interface`).
    pub interface: String,
    /// In the cycle (the enable, the check's pulses and the shutdown too): a frame not back
    /// within this is lost, us (less than `run.period_ns`). A lost frame is a missed cycle for
    /// its period, not a fault: `safety.max_consecutive_misses` periods in a row with one,
    /// or one with the link's carrier gone, are (the driver's `ethercat::link`). It is not
    /// sent again: the next period's frame carries the same outputs. The default, half a
    /// period, is ten times what three drives on a real bus take (tens of us) and above the
    /// virtual drives' round trips on this VM outside the host's stalls (docs/ETHERCAT.md).
    pub frame_timeout_us: u64,
    /// At start-up (discovery, the SII and SDO reads, the state changes up to OP requested):
    /// resends of a frame not back within `startup_frame_timeout_ms`; after the last one the
    /// start fails. A start-up frame is given `(1 + frame_retries) x
    /// startup_frame_timeout_ms` in all.
    pub frame_retries: u8,
    /// At start-up (discovery, the SDOs, the state changes up to SAFE-OP), before any cycle:
    /// a frame not back within this is sent again (`frame_retries`), ms. Generous: nothing
    /// waits on a start-up frame but the start, and a stall of the host must not fail it.
    pub startup_frame_timeout_ms: u64,
    /// The drives latch their inputs (at SYNC1) this long before each sampling instant of
    /// the loop, us: the frame sent at the sampling instant must pass the drives after the
    /// latch, or it carries the inputs of the period before. It covers the error of the DC
    /// clocks' alignment to the host's clock at start-up (a few us when the bus is quiet);
    /// the samples are this much older than their time stamps.
    pub input_latch_lead_us: u64,
    /// The drives apply the target torque (at SYNC0) this long after each sampling instant,
    /// us: the torque frame of a cycle must reach them by then, or its torque acts a period
    /// later. The shorter, the less transport between a sample and its torque (the
    /// simulated plant applies it at its arrival); long enough for the sample -> controller
    /// -> gate -> plant -> frame path of nearly every cycle (on this VM its p50 is 60-75 us,
    /// its p99 390-1400 us: 2 % of the torques came after a 400 us shift, docs/BENCHMARKS.md).
    pub output_shift_us: u64,
    /// How the drives are synchronised ([`SyncMode`]; auto: by their SII).
    pub sync_mode: SyncMode,
    /// Largest difference between a drive's rated torque 0x6076 and the axis's
    /// `rated_torque_mnm` a start accepts, per mille of the configured value.
    pub rated_torque_tolerance_permille: u16,
    /// The stack's start time T0 is this long after `supervisor run` starts the processes,
    /// ms: the plant opens the bus before it (discovery, the SII and SDO reads, the DC checks;
    /// about 1.5 s for three emulated drives on this VM).
    pub start_margin_ms: u64,
    /// Longest wait for the drives to reach Operation enabled, ms.
    pub enable_timeout_ms: u64,
    /// Longest time of each shutdown step (quick stop, then disable voltage), ms.
    pub shutdown_step_ms: u64,
    /// SCHED_FIFO priority of the tx/rx thread (pinned to `realtime.plant_core`).
    pub txrx_priority: u8,
    /// An operator's request (`supervisor run --fault-reset`): at start, every drive found in
    /// Fault gets one fault reset (a rising edge of controlword bit 7) before the enable.
    /// Without it a drive in Fault refuses the start, naming the drive: a fault is never
    /// reset by the stack on its own. In a file it is a standing request for every start.
    pub fault_reset_at_start: bool,
    /// The three joints' drives, joint 0 first.
    pub axes: [EthercatAxisConfig; 3],
}

impl Default for EthercatConfig {
    fn default() -> Self {
        let axis = |p| EthercatAxisConfig {
            slave_position: p,
            ..EthercatAxisConfig::default()
        };
        Self {
            interface: String::new(),
            frame_timeout_us: 500,
            frame_retries: 2,
            startup_frame_timeout_ms: 100,
            input_latch_lead_us: 50,
            output_shift_us: 400,
            sync_mode: SyncMode::Auto,
            rated_torque_tolerance_permille: 10,
            start_margin_ms: 4000,
            enable_timeout_ms: 3000,
            shutdown_step_ms: 500,
            txrx_priority: 75,
            fault_reset_at_start: false,
            axes: [axis(0), axis(1), axis(2)],
        }
    }
}

/// The checks of an interface name (`hardware.ethercat.interface`): 1 to 15 characters, no
/// `/`, whitespace or NUL (what Linux accepts).
pub fn check_interface_name(name: &str) -> Result<(), ConfigError> {
    if name.is_empty() {
        return Err(ConfigError::Invalid(
            "hardware.ethercat.interface is empty: give the bus's network interface \
             (--ethercat-interface IF)"
                .into(),
        ));
    }
    if name.len() > MAX_INTERFACE_NAME
        || name
            .chars()
            .any(|c| c == '/' || c == '\0' || c.is_whitespace() || c == ':')
        || name == "."
        || name == ".."
    {
        return Err(ConfigError::Invalid(format!(
            "hardware.ethercat.interface {name:?} is not a valid interface name (1 to \
             {MAX_INTERFACE_NAME} characters, no '/', ':' or whitespace)"
        )));
    }
    Ok(())
}

impl EthercatConfig {
    /// Longest the plant's shutdown of the drives takes while the bus answers, ms: the quick
    /// stop and the disable voltage (`shutdown_step_ms` each), then the wait for PRE-OP (one
    /// more). A supervisor that stops the plant waits this much longer before it kills it.
    pub fn shutdown_bound_ms(&self) -> u64 {
        3 * self.shutdown_step_ms
    }

    /// Checks `[hardware.ethercat]` (`used`: `hardware.plant = "ethercat"`; an unused section
    /// may leave the interface empty); the message names the key.
    pub(super) fn validate(&self, used: bool) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if used || !self.interface.is_empty() {
            check_interface_name(&self.interface)?;
        }
        if self.fault_reset_at_start && !used {
            return bad(
                "hardware.ethercat.fault_reset_at_start (--fault-reset) resets EtherCAT drives: \
                 it needs hardware.plant = \"ethercat\" (--plant ethercat)"
                    .into(),
            );
        }
        if !(MIN_FRAME_TIMEOUT_US..=MAX_FRAME_TIMEOUT_US).contains(&self.frame_timeout_us) {
            return bad(format!(
                "hardware.ethercat.frame_timeout_us must be {MIN_FRAME_TIMEOUT_US} to \
                 {MAX_FRAME_TIMEOUT_US} (and less than run.period_ns), got {}",
                self.frame_timeout_us
            ));
        }
        if self.frame_retries > MAX_FRAME_RETRIES {
            return bad(format!(
                "hardware.ethercat.frame_retries must be 0 to {MAX_FRAME_RETRIES}, got {}",
                self.frame_retries
            ));
        }
        if !(1..=10_000).contains(&self.startup_frame_timeout_ms) {
            return bad(format!(
                "hardware.ethercat.startup_frame_timeout_ms must be 1 to 10000, got {}",
                self.startup_frame_timeout_ms
            ));
        }
        if self.input_latch_lead_us > MAX_INPUT_LATCH_LEAD_US {
            return bad(format!(
                "hardware.ethercat.input_latch_lead_us must be 0 to {MAX_INPUT_LATCH_LEAD_US}, \
                 got {}",
                self.input_latch_lead_us
            ));
        }
        if self.output_shift_us == 0 {
            return bad("hardware.ethercat.output_shift_us must be more than 0".into());
        }
        if self.rated_torque_tolerance_permille > 1000 {
            return bad(format!(
                "hardware.ethercat.rated_torque_tolerance_permille must be 0 to 1000, got {}",
                self.rated_torque_tolerance_permille
            ));
        }
        if !(1000..=60_000).contains(&self.start_margin_ms) {
            return bad(format!(
                "hardware.ethercat.start_margin_ms must be 1000 to 60000, got {}",
                self.start_margin_ms
            ));
        }
        if !(1..=60_000).contains(&self.enable_timeout_ms) {
            return bad(format!(
                "hardware.ethercat.enable_timeout_ms must be 1 to 60000, got {}",
                self.enable_timeout_ms
            ));
        }
        if !(1..=10_000).contains(&self.shutdown_step_ms) {
            return bad(format!(
                "hardware.ethercat.shutdown_step_ms must be 1 to 10000, got {}",
                self.shutdown_step_ms
            ));
        }
        if !(1..=99).contains(&self.txrx_priority) {
            return bad(format!(
                "hardware.ethercat.txrx_priority must be 1 to 99, got {}",
                self.txrx_priority
            ));
        }
        for (i, a) in self.axes.iter().enumerate() {
            a.validate(i)?;
            if let Some(j) = self.axes[..i]
                .iter()
                .position(|b| b.slave_position == a.slave_position)
            {
                return bad(format!(
                    "hardware.ethercat.axes[{i}].slave_position ({}) is also axes[{j}]'s: one \
                     drive per joint",
                    a.slave_position
                ));
            }
        }
        Ok(())
    }
}

impl HardwareConfig {
    /// Checks `[hardware]`; the message names the key.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        self.ethercat.validate(self.plant == PlantKind::Ethercat)
    }
}

#[cfg(test)]
mod tests {
    use super::super::StackConfig;
    use super::*;

    fn ethercat(extra: &str) -> Result<StackConfig, ConfigError> {
        StackConfig::from_toml_str(
            &format!(
                "[run]\nclock = \"realtime\"\n[hardware]\nplant = \"ethercat\"\n\
                 [hardware.ethercat]\ninterface = \"veth0\"\n{extra}"
            ),
            None,
        )
    }

    fn message(r: Result<StackConfig, ConfigError>) -> String {
        r.expect_err("must be refused").to_string()
    }

    #[test]
    fn when_aligning_t0_expect_the_next_sync0_instant_at_or_after_it() {
        let p = 1_000_000;
        for t0 in [
            2_000_000_000u64,
            2_000_000_001,
            5_946_684_800,
            7_123_456_789,
        ] {
            let a = ethercat_aligned_t0(t0, p);
            assert!(a >= t0 && a - t0 < p, "{t0} -> {a}");
            assert_eq!((a - ETHERCRAB_EPOCH_OFFSET_NS) % p, 0);
        }
    }

    #[test]
    fn when_the_defaults_expect_the_simulation_and_a_valid_unused_section() {
        let cfg = StackConfig::default();
        assert_eq!(cfg.hardware.plant, PlantKind::Sim);
        cfg.validate().unwrap();
        // Three distinct drives whose torque covers the default safety limit.
        for a in &cfg.hardware.ethercat.axes {
            assert!(a.max_joint_torque_nm() >= cfg.safety.torque_limit_nm);
        }
    }

    #[test]
    fn when_a_full_section_is_given_expect_it_parsed_and_round_tripped() {
        let axes = (0..3)
            .map(|i| {
                format!(
                    "[[hardware.ethercat.axes]]\nslave_position = {}\ncounts_per_rev = 131072\n\
                     gear_ratio = 12.5\ndirection = -1\nzero_offset_rad = 0.25\n\
                     rated_torque_mnm = 3000\nmax_torque_permille = 800\n\
                     torque_limit_object = \"0x60e0\"\nwrite_rated_torque = true\n",
                    2 - i
                )
            })
            .collect::<String>();
        let cfg = ethercat(&format!(
            "sync_mode = \"sync0\"\nrated_torque_tolerance_permille = 50\n{axes}"
        ))
        .unwrap();
        let e = &cfg.hardware.ethercat;
        assert_eq!(e.interface, "veth0");
        assert_eq!(e.axes[0].slave_position, 2);
        assert_eq!(e.axes[2].direction, -1);
        assert_eq!(e.axes[1].max_torque_permille, 800);
        assert_eq!(
            e.axes[1].torque_limit_object,
            TorqueLimitObject::TorqueLimits
        );
        assert!(e.axes[0].write_rated_torque);
        assert_eq!(e.sync_mode, SyncMode::Sync0);
        assert_eq!(e.rated_torque_tolerance_permille, 50);
        let back = StackConfig::from_toml_str(&cfg.to_toml_string(), None).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn when_a_value_is_out_of_range_expect_the_error_names_the_key() {
        let axis = |k: &str, v: &str| {
            let mut s = String::new();
            for i in 0..3 {
                s += &format!("[[hardware.ethercat.axes]]\nslave_position = {i}\n");
                if i == 1 {
                    s += &format!("{k} = {v}\n");
                }
            }
            s
        };
        for (k, v) in [
            ("counts_per_rev", "0"),
            ("gear_ratio", "0.0"),
            ("gear_ratio", "nan"),
            ("direction", "0"),
            ("direction", "2"),
            ("zero_offset_rad", "inf"),
            ("rated_torque_mnm", "0"),
            ("max_torque_permille", "0"),
            ("max_torque_permille", "40000"),
        ] {
            let m = message(ethercat(&axis(k, v)));
            assert!(
                m.contains(&format!("hardware.ethercat.axes[1].{k}")),
                "{k}={v}: {m}"
            );
        }
        for (k, v) in [
            ("frame_timeout_us", "0"),
            ("startup_frame_timeout_ms", "0"),
            ("startup_frame_timeout_ms", "10001"),
            ("input_latch_lead_us", "401"),
            ("output_shift_us", "0"),
            ("enable_timeout_ms", "0"),
            ("shutdown_step_ms", "0"),
            ("txrx_priority", "0"),
            ("rated_torque_tolerance_permille", "1001"),
            ("start_margin_ms", "999"),
        ] {
            let m = message(ethercat(&format!("{k} = {v}\n")));
            assert!(m.contains(&format!("hardware.ethercat.{k}")), "{k}: {m}");
        }
    }

    #[test]
    fn when_an_object_or_sync_mode_is_unknown_expect_the_key_and_the_choices_named() {
        let axes =
            "[[hardware.ethercat.axes]]\nslave_position = 0\ntorque_limit_object = \"0x6073\"\n";
        let m = message(ethercat(axes));
        assert!(
            m.contains("torque_limit_object") && m.contains("0x60e0") && m.contains("none"),
            "{m}"
        );
        let m = message(ethercat("sync_mode = \"dc\"\n"));
        assert!(m.contains("sync_mode") && m.contains("sync0-sync1"), "{m}");
    }

    #[test]
    fn when_the_defaults_expect_auto_objects_auto_sync_and_the_rated_torque_checked_not_written() {
        let e = EthercatConfig::default();
        assert_eq!(e.sync_mode, SyncMode::Auto);
        for a in &e.axes {
            assert_eq!(a.torque_limit_object, TorqueLimitObject::Auto);
            assert!(!a.write_rated_torque);
        }
        for (o, name) in [
            (TorqueLimitObject::Auto, "auto"),
            (TorqueLimitObject::MaxTorque, "0x6072"),
            (TorqueLimitObject::TorqueLimits, "0x60e0"),
            (TorqueLimitObject::None, "none"),
        ] {
            assert_eq!(o.as_str(), name);
        }
        for (m, name) in [
            (SyncMode::Auto, "auto"),
            (SyncMode::Sync0Sync1, "sync0-sync1"),
            (SyncMode::Sync0, "sync0"),
            (SyncMode::Sm, "sm"),
        ] {
            assert_eq!(m.as_str(), name);
            let c = ethercat(&format!("sync_mode = \"{name}\"\n")).expect(name);
            assert_eq!(c.hardware.ethercat.sync_mode, m);
        }
    }

    #[test]
    fn when_the_latch_lead_and_output_shift_leave_no_room_in_the_period_expect_refused() {
        let ok = ethercat("input_latch_lead_us = 300\noutput_shift_us = 600\n")
            .expect("300 + 600 us of 1 ms");
        assert_eq!(ok.hardware.ethercat.output_shift_us, 600);
        let period = |extra: &str| {
            StackConfig::from_toml_str(
                &format!(
                    "[run]\nclock = \"realtime\"\nperiod_ns = 500000\n[hardware]\n\
                     plant = \"ethercat\"\n[hardware.ethercat]\ninterface = \"veth0\"\n\
                     frame_timeout_us = 200\n{extra}"
                ),
                None,
            )
        };
        // The default 400 us shift and 50 us lead fill 0.5 ms but for 50 us: refused.
        let m = message(period(""));
        for key in [
            "hardware.ethercat.input_latch_lead_us",
            "hardware.ethercat.output_shift_us",
            "run.period_ns",
        ] {
            assert!(m.contains(key), "{key}: {m}");
        }
        period("output_shift_us = 200\n").expect("50 + 200 us of 0.5 ms");
    }

    #[test]
    fn when_the_frame_deadline_is_not_within_the_period_expect_refused_naming_both_keys() {
        let m = message(ethercat("frame_timeout_us = 1000\n"));
        for key in ["hardware.ethercat.frame_timeout_us", "run.period_ns"] {
            assert!(m.contains(key), "{key}: {m}");
        }
        let ok = ethercat("frame_timeout_us = 999\n").expect("999 us of 1 ms");
        assert_eq!(ok.hardware.ethercat.frame_timeout_us, 999);
    }

    #[test]
    fn when_a_fault_reset_is_asked_without_ethercat_expect_refused_naming_the_key() {
        let m = message(StackConfig::from_toml_str(
            "[hardware.ethercat]\nfault_reset_at_start = true\n",
            None,
        ));
        assert!(m.contains("hardware.ethercat.fault_reset_at_start"), "{m}");
        assert!(m.contains("--plant ethercat"), "{m}");
        let c = ethercat("fault_reset_at_start = true\n").expect("with ethercat");
        assert!(c.hardware.ethercat.fault_reset_at_start);
    }

    #[test]
    fn when_two_axes_share_a_drive_expect_refused_naming_both() {
        let axes = "[[hardware.ethercat.axes]]\nslave_position = 0\n\
                    [[hardware.ethercat.axes]]\nslave_position = 1\n\
                    [[hardware.ethercat.axes]]\nslave_position = 0\n";
        let m = message(ethercat(axes));
        assert!(
            m.contains("axes[2].slave_position") && m.contains("axes[0]"),
            "{m}"
        );
    }

    #[test]
    fn when_not_three_axes_expect_a_parse_error_naming_axes() {
        let m = message(ethercat("[[hardware.ethercat.axes]]\nslave_position = 0\n"));
        assert!(m.contains("axes"), "{m}");
    }

    #[test]
    fn when_the_interface_is_missing_or_invalid_expect_refused() {
        let m = message(StackConfig::from_toml_str(
            "[run]\nclock = \"realtime\"\n[hardware]\nplant = \"ethercat\"\n",
            None,
        ));
        assert!(m.contains("hardware.ethercat.interface is empty"), "{m}");
        for name in ["a/b", "has space", "sixteen-chars-xx", ".."] {
            assert!(check_interface_name(name).is_err(), "{name}");
        }
        check_interface_name("enp2s0").unwrap();
    }

    #[test]
    fn when_ethercat_in_lockstep_expect_refused() {
        let m = message(StackConfig::from_toml_str(
            "[run]\nclock = \"lockstep\"\n[hardware]\nplant = \"ethercat\"\n\
             [hardware.ethercat]\ninterface = \"veth0\"\n",
            None,
        ));
        assert!(
            m.contains("hardware.plant") && m.contains("realtime"),
            "{m}"
        );
    }

    #[test]
    fn when_the_safety_limit_exceeds_a_drives_max_torque_expect_refused_naming_it() {
        let axes = "[[hardware.ethercat.axes]]\nslave_position = 0\n\
                    [[hardware.ethercat.axes]]\nslave_position = 1\nmax_torque_permille = 500\n\
                    [[hardware.ethercat.axes]]\nslave_position = 2\n";
        let m = message(ethercat(axes));
        assert!(
            m.contains("safety.torque_limit_nm")
                && m.contains("hardware.ethercat.axes[1].max_torque_permille"),
            "{m}"
        );
    }
}
