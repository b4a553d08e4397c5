//! How the drives are synchronised, decided at start-up, and the checks that a drive's DC
//! clock and SYNC0 pulses run: pure (the driver reads the registers, these decide).
//!
//! The mode ([`Timing`]) comes from `hardware.ethercat.sync_mode`, or, with `auto`, from what
//! every drive supports: its ESC's DC (register 0x0008) and its SII's DC op modes
//! ([`super::sii::DcOpMode`]: `AssignActivate` 0x0700 SYNC0 and SYNC1, 0x0300 SYNC0):
//!
//! - [`Timing::Sync0Sync1`]: the outputs are taken at SYNC0, `output_shift_us` after each
//!   sampling instant; the inputs latched at SYNC1, `input_latch_lead_us` before the next.
//! - [`Timing::Sync0`]: outputs and inputs both at SYNC0, `input_latch_lead_us` before each
//!   sampling instant: the sample is fresh, and its torque waits for the next SYNC0 (a
//!   period, less the lead). Placing SYNC0 after the sample instead would give the same
//!   transport with a sample 0.6 periods old.
//! - [`Timing::Sm`]: no DC events; the drives take the outputs and latch the inputs as each
//!   frame passes (SyncManager-synchronous). The readings are dated by the frame's passage
//!   (the DC system time it read, when a drive has a clock) or by the time asked.

use core::fmt;

use delta_core::config::{EthercatConfig, SyncMode};

use super::identity::DriveId;
use super::sii::DcOpMode;

/// The synchronisation the driver runs (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// SYNC0 for the outputs, SYNC1 for the inputs.
    Sync0Sync1,
    /// SYNC0 for both.
    Sync0,
    /// SyncManager-synchronous: at each frame.
    Sm,
}

impl Timing {
    /// The name of `hardware.ethercat.sync_mode` that forces it.
    pub fn key_value(self) -> &'static str {
        match self {
            Self::Sync0Sync1 => SyncMode::Sync0Sync1.as_str(),
            Self::Sync0 => SyncMode::Sync0.as_str(),
            Self::Sm => SyncMode::Sm.as_str(),
        }
    }

    /// The DC events of this mode are generated (SYNC0 runs).
    pub fn uses_sync0(self) -> bool {
        !matches!(self, Self::Sm)
    }

    /// How far SYNC0 fires after each sampling instant (negative: before), ns.
    pub fn sync0_after_sample_ns(self, e: &EthercatConfig) -> i64 {
        match self {
            Self::Sync0Sync1 => (e.output_shift_us * 1000) as i64,
            Self::Sync0 => -((e.input_latch_lead_us * 1000) as i64),
            Self::Sm => 0,
        }
    }

    /// The drives latch their inputs this long after each SYNC0, ns (none: at each frame).
    pub fn latch_after_sync0_ns(self, e: &EthercatConfig, period_ns: u64) -> Option<u64> {
        match self {
            Self::Sync0Sync1 => {
                Some(period_ns.saturating_sub((e.output_shift_us + e.input_latch_lead_us) * 1000))
            }
            Self::Sync0 => Some(0),
            Self::Sm => None,
        }
    }

    /// What runs, for the start-up's timing line and the plant's exit line.
    pub fn describe(self, e: &EthercatConfig) -> String {
        match self {
            Self::Sync0Sync1 => format!(
                "SYNC0 and SYNC1: outputs taken at SYNC0 {} us after each sampling instant, \
                 inputs latched at SYNC1 {} us before it",
                e.output_shift_us, e.input_latch_lead_us
            ),
            Self::Sync0 => format!(
                "SYNC0 only: inputs latched and outputs taken at SYNC0, {} us before each \
                 sampling instant (a torque acts at the next SYNC0, a period after its sample)",
                e.input_latch_lead_us
            ),
            Self::Sm => "SM-synchronous (no DC events): outputs taken and inputs latched as \
                         each frame passes; readings dated by the frame's passage"
                .to_string(),
        }
    }
}

impl fmt::Display for Timing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key_value())
    }
}

/// What one drive supports, for [`choose`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DriveSync {
    /// The drive.
    pub id: DriveId,
    /// Its ESC has a DC unit (register 0x0008).
    pub esc_dc: bool,
    /// Its SII's DC op modes.
    pub dc_modes: Vec<DcOpMode>,
}

impl DriveSync {
    /// The best mode this drive's SII offers.
    fn best(&self) -> Timing {
        if !self.esc_dc {
            return Timing::Sm;
        }
        if self.dc_modes.iter().any(|m| m.sync0() && m.sync1()) {
            Timing::Sync0Sync1
        } else if self.dc_modes.iter().any(DcOpMode::sync0) {
            Timing::Sync0
        } else {
            Timing::Sm
        }
    }

    /// What it offers of DC, for the messages: "its SII's DC op modes ...".
    pub fn modes(&self) -> String {
        if !self.esc_dc {
            return "its ESC has no DC".into();
        }
        if self.dc_modes.is_empty() {
            return "its SII has no DC op mode".into();
        }
        let list: Vec<String> = self.dc_modes.iter().map(DcOpMode::describe).collect();
        format!("its SII's DC op modes {}", list.join(", "))
    }
}

/// The mode decided and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Decision {
    /// The mode.
    pub timing: Timing,
    /// Why (configured, or the drive that limits it and what its SII says).
    pub why: String,
    /// Drives whose SII does not list the configured mode (a warning each).
    pub warnings: Vec<String>,
}

/// Why a configured mode cannot run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SyncRefused {
    /// The drive.
    pub id: DriveId,
    /// The mode asked for.
    pub asked: Timing,
}

impl fmt::Display for SyncRefused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} has no DC unit (ESC feature register 0x0008): hardware.ethercat.sync_mode = \
             \"{}\" cannot run on it; use \"sm\" (or \"auto\")",
            self.id, self.asked
        )
    }
}

/// Decides the mode for `drives` under `mode` (module docs).
pub fn choose(mode: SyncMode, drives: &[DriveSync]) -> Result<Decision, SyncRefused> {
    let forced = match mode {
        SyncMode::Auto => None,
        SyncMode::Sync0Sync1 => Some(Timing::Sync0Sync1),
        SyncMode::Sync0 => Some(Timing::Sync0),
        SyncMode::Sm => Some(Timing::Sm),
    };
    if let Some(t) = forced {
        let mut warnings = Vec::new();
        for d in drives {
            if t.uses_sync0() && !d.esc_dc {
                return Err(SyncRefused {
                    id: d.id.clone(),
                    asked: t,
                });
            }
            let rank = |t: Timing| match t {
                Timing::Sm => 0,
                Timing::Sync0 => 1,
                Timing::Sync0Sync1 => 2,
            };
            if rank(d.best()) < rank(t) {
                warnings.push(format!(
                    "{}: hardware.ethercat.sync_mode = \"{t}\" is configured, but {} (it \
                     offers \"{}\" at best)",
                    d.id,
                    d.modes(),
                    d.best()
                ));
            }
        }
        return Ok(Decision {
            timing: t,
            why: format!("configured (hardware.ethercat.sync_mode = \"{t}\")"),
            warnings,
        });
    }
    let mut timing = Timing::Sync0Sync1;
    let mut why = "every drive's SII offers SYNC0 and SYNC1".to_string();
    for d in drives {
        let best = d.best();
        let weaker = matches!(
            (timing, best),
            (Timing::Sync0Sync1, Timing::Sync0 | Timing::Sm) | (Timing::Sync0, Timing::Sm)
        );
        if weaker {
            timing = best;
            why = format!("auto: {} ({})", d.id, d.modes());
        }
    }
    Ok(Decision {
        timing,
        why,
        warnings: Vec::new(),
    })
}

/// Two reads of a drive's DC system time (0x0910), each dated on the host's clock at the
/// middle of its round trip: `(host_ns, dc_ns)`.
pub type ClockReads = [(u64, u64); 2];

/// The DC clock advanced by less than this share of the host's time, or more than its
/// inverse: it does not run (a real clock is within 100 ppm; this bound leaves the reads'
/// round trips and a stall of the host room).
pub const CLOCK_RATE_BOUND: f64 = 0.5;

/// Why a drive that claims DC is refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DcFault {
    /// Its system time did not advance with the host's clock.
    ClockStuck {
        /// Host time between the two reads, ns.
        host_ns: u64,
        /// DC time between them, ns (negative: backwards).
        dc_ns: i64,
    },
    /// Its next SYNC0 pulse (0x0990) did not advance by whole periods while its clock ran.
    PulsesStuck {
        /// The two reads of 0x0990.
        next_pulse_ns: [u64; 2],
        /// The DC system time between them, ns.
        dc_ns: i64,
        /// The SYNC0 period, ns.
        period_ns: u64,
    },
}

impl fmt::Display for DcFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ClockStuck { host_ns, dc_ns } => write!(
                f,
                "its DC system time (0x0910) advanced {:.3} ms while the host's clock advanced \
                 {:.3} ms: its clock does not run",
                *dc_ns as f64 / 1e6,
                *host_ns as f64 / 1e6
            ),
            Self::PulsesStuck {
                next_pulse_ns,
                dc_ns,
                period_ns,
            } => write!(
                f,
                "its next SYNC0 pulse (0x0990) read {} then {} ns while its system time \
                 advanced {:.3} ms ({:.1} periods of {} us): its SYNC0 does not run",
                next_pulse_ns[0],
                next_pulse_ns[1],
                *dc_ns as f64 / 1e6,
                *dc_ns as f64 / *period_ns as f64,
                period_ns / 1000
            ),
        }
    }
}

/// Checks that a DC clock runs with the host's ([`CLOCK_RATE_BOUND`]).
pub fn check_clock(reads: ClockReads) -> Result<(), DcFault> {
    let host_ns = reads[1].0.saturating_sub(reads[0].0);
    let dc_ns = reads[1].1.wrapping_sub(reads[0].1) as i64;
    let rate = dc_ns as f64 / host_ns.max(1) as f64;
    if (CLOCK_RATE_BOUND..=1.0 / CLOCK_RATE_BOUND).contains(&rate) {
        Ok(())
    } else {
        Err(DcFault::ClockStuck { host_ns, dc_ns })
    }
}

/// Checks that SYNC0 runs: `next_pulse_ns` (0x0990) read at DC system times `dc_ns`, at least
/// two periods apart, advanced by a whole number of periods (to 1 us), at least one, and no
/// more than the clock did (plus one).
pub fn check_pulses(
    next_pulse_ns: [u64; 2],
    dc_ns: [u64; 2],
    period_ns: u64,
) -> Result<(), DcFault> {
    let period_ns = period_ns.max(1);
    let ran = dc_ns[1].wrapping_sub(dc_ns[0]) as i64;
    let moved = next_pulse_ns[1].wrapping_sub(next_pulse_ns[0]) as i64;
    let whole = moved.rem_euclid(period_ns as i64);
    let aligned = whole <= 1000 || period_ns as i64 - whole <= 1000;
    let periods = (moved + period_ns as i64 / 2).div_euclid(period_ns as i64);
    let ran_periods = ran / period_ns as i64;
    if moved > 0 && aligned && periods >= 1 && periods <= ran_periods + 1 {
        Ok(())
    } else {
        Err(DcFault::PulsesStuck {
            next_pulse_ns,
            dc_ns: ran,
            period_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive(position: u16, esc_dc: bool, modes: &[u16]) -> DriveSync {
        DriveSync {
            id: DriveId {
                position,
                name: "d".into(),
                ..DriveId::default()
            },
            esc_dc,
            dc_modes: modes
                .iter()
                .map(|a| DcOpMode {
                    name: format!("m{a:x}"),
                    assign_activate: *a,
                    sync0_cycle_ns: 0,
                })
                .collect(),
        }
    }

    #[test]
    fn when_auto_expect_the_best_mode_every_drive_offers() {
        let both = drive(0, true, &[0x0000, 0x0700]);
        let sync0 = drive(1, true, &[0x0000, 0x0300]);
        let none = drive(2, true, &[]);
        let d = choose(SyncMode::Auto, &[both.clone(), both.clone()]).unwrap();
        assert_eq!(d.timing, Timing::Sync0Sync1);
        let d = choose(SyncMode::Auto, &[both.clone(), sync0.clone()]).unwrap();
        assert_eq!(d.timing, Timing::Sync0);
        assert!(
            d.why.contains("position 1") && d.why.contains("0x0300"),
            "{}",
            d.why
        );
        let d = choose(SyncMode::Auto, &[sync0.clone(), none, both.clone()]).unwrap();
        assert_eq!(d.timing, Timing::Sm);
        assert!(d.why.contains("no DC op mode"), "{}", d.why);
        let d = choose(SyncMode::Auto, &[drive(0, false, &[0x0700])]).unwrap();
        assert_eq!(d.timing, Timing::Sm);
        assert!(d.why.contains("ESC has no DC"), "{}", d.why);
    }

    #[test]
    fn when_a_mode_is_configured_expect_it_run_with_a_warning_where_the_sii_lacks_it() {
        let sync0 = drive(1, true, &[0x0300]);
        let d = choose(SyncMode::Sync0Sync1, std::slice::from_ref(&sync0)).unwrap();
        assert_eq!(d.timing, Timing::Sync0Sync1);
        assert_eq!(d.warnings.len(), 1);
        assert!(
            d.warnings[0].contains("\"sync0\" at best"),
            "{:?}",
            d.warnings
        );
        let d = choose(SyncMode::Sm, &[sync0]).unwrap();
        assert_eq!((d.timing, d.warnings.len()), (Timing::Sm, 0));
        let refused = choose(SyncMode::Sync0, &[drive(2, false, &[])]).unwrap_err();
        assert!(
            refused.to_string().contains("position 2") && refused.to_string().contains("\"sm\""),
            "{refused}"
        );
    }

    #[test]
    fn when_the_modes_place_the_events_expect_sync0_after_or_before_the_sample() {
        let e = EthercatConfig::default();
        let p = 1_000_000;
        assert_eq!(Timing::Sync0Sync1.sync0_after_sample_ns(&e), 400_000);
        assert_eq!(
            Timing::Sync0Sync1.latch_after_sync0_ns(&e, p),
            Some(550_000)
        );
        assert_eq!(Timing::Sync0.sync0_after_sample_ns(&e), -50_000);
        assert_eq!(Timing::Sync0.latch_after_sync0_ns(&e, p), Some(0));
        assert_eq!(Timing::Sm.latch_after_sync0_ns(&e, p), None);
        for t in [Timing::Sync0Sync1, Timing::Sync0, Timing::Sm] {
            assert!(!t.describe(&e).is_empty());
        }
    }

    #[test]
    fn when_a_clock_runs_stops_or_races_expect_it_judged_so() {
        const S: u64 = 5_000_000_000;
        assert!(check_clock([(S, 7), (S + 50_000_000, 7 + 50_010_000)]).is_ok());
        let stuck = check_clock([(S, 7), (S + 50_000_000, 7)]).unwrap_err();
        assert!(stuck.to_string().contains("advanced 0.000 ms"), "{stuck}");
        assert!(check_clock([(S, 7), (S + 50_000_000, 7 + 500_000_000)]).is_err());
        assert!(
            check_clock([(S, 9), (S + 50_000_000, 7)]).is_err(),
            "backwards"
        );
    }

    #[test]
    fn when_pulses_advance_by_whole_periods_expect_running_else_refused() {
        let p = 1_000_000;
        let t = 10_000_000_000;
        assert!(check_pulses([t + p, t + 6 * p], [t + 300, t + 5 * p + 300], p).is_ok());
        // KickCAT's ESC: 0x0990 reads the start time written, whatever the clock.
        let stuck = check_pulses([t, t], [t + 300, t + 5 * p + 300], p).unwrap_err();
        assert!(stuck.to_string().contains("does not run"), "{stuck}");
        // Off the grid, or further than the clock ran.
        assert!(check_pulses([t + p, t + 3 * p + 400_000], [t, t + 5 * p], p).is_err());
        assert!(check_pulses([t + p, t + 20 * p], [t, t + 5 * p], p).is_err());
    }
}
