//! What the cyclic exchange makes of a frame that does not come back in time.
//!
//! A real bus loses a frame now and then (a bit error, a switch in the way, the host's own
//! stall before the reply was taken), and this VM's host stalls a vCPU for several ms. A frame
//! lost or back after its deadline (`hardware.ethercat.frame_timeout_us`) is therefore a
//! **missed cycle for its period**, not a fault at once:
//!
//! - the sampling frame: the period has no reading, and the plant publishes no sample for it
//!   (the controller holds its last command, which the gate counts late, as after a stall of
//!   the host); the drives hold the torque they have;
//! - the torque frame: the torque reaches the drives with the next frame (the outputs of the
//!   process image go out in every frame), a period late; the readings report the torque
//!   that was in effect, not the one that was meant.
//!
//! Periods with a lost frame count under the rule the gate applies to late or missed cycles,
//! `safety.max_consecutive_misses` in a row: that many latch the hardware fault
//! (`fault::FRAME_LOST`, [`FrameLoss`]). A dead link is a fault at the first lost frame: the
//! interface reports no carrier ([`Carrier`], `fault::LINK_DOWN`), which is what a pulled
//! cable, a drive powered off or the far end of a veth pair set down look like to the NIC.
//! A reply that comes after its frame's deadline is counted by the frame pump
//! (`txrx::TxRxCounters::stray_replies`), not logged.
//!
//! Nothing here allocates; [`Carrier::is_up`] is one `pread` of a descriptor opened at
//! start-up, made only when a frame was lost.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::Path;

/// The interface's carrier, as `/sys/class/net/<if>/carrier` tells it (the driver's
/// `netif_carrier_ok`: immediate, where the `IFF_RUNNING` of `SIOCGIFFLAGS` follows the
/// link watch, up to a second later).
#[derive(Debug)]
pub struct Carrier {
    file: Option<File>,
}

impl Carrier {
    /// Opens the carrier file of `interface` (none when the system has no such file: the
    /// link is then taken as up, and only the run of lost frames detects a dead bus).
    pub fn open(interface: &str) -> Self {
        let path = Path::new("/sys/class/net").join(interface).join("carrier");
        Self {
            file: File::open(path).ok(),
        }
    }

    /// True unless the interface reports no carrier. An interface set down cannot be read
    /// (EINVAL): no carrier.
    pub fn is_up(&self) -> bool {
        let Some(f) = &self.file else {
            return true;
        };
        let mut buf = [0u8; 4];
        match f.read_at(&mut buf, 0) {
            Ok(n) if n > 0 => buf[0] == b'1',
            _ => false,
        }
    }
}

/// The run of periods with a lost frame ([module docs](self)): `limit` in a row latch the
/// fault. The counting is per period, whichever of its frames (sampling, torque) was lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLoss {
    /// Periods in a row with a lost frame that latch the fault (`safety.max_consecutive_misses`).
    limit: u32,
    /// Periods in a row, before this one, with a lost frame.
    run: u32,
    /// A frame of this period was lost.
    this_period: bool,
    /// Sampling frames lost (periods without a reading).
    pub sampling_lost: u64,
    /// Torque frames lost (torques that reached the drives a period late).
    pub torque_lost: u64,
    /// The longest run of periods with a lost frame.
    pub longest_run: u32,
}

/// Which frame of a period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameKind {
    /// The frame that reads the inputs at the sampling instant.
    Sampling,
    /// The frame that carries the gated torque (and the torque off).
    Torque,
}

impl FrameLoss {
    /// No frame lost yet; `limit` periods in a row with one latch the fault (at least 1).
    pub fn new(limit: u32) -> Self {
        Self {
            limit: limit.max(1),
            run: 0,
            this_period: false,
            sampling_lost: 0,
            torque_lost: 0,
            longest_run: 0,
        }
    }

    /// A new period begins (at its sampling frame).
    pub fn begin_period(&mut self) {
        self.run = if self.this_period {
            self.run.saturating_add(1)
        } else {
            0
        };
        self.this_period = false;
    }

    /// A frame of this period was lost; true when the run of periods with a lost frame, this
    /// one included, reached the limit (the fault latches).
    pub fn lost(&mut self, kind: FrameKind) -> bool {
        match kind {
            FrameKind::Sampling => self.sampling_lost += 1,
            FrameKind::Torque => self.torque_lost += 1,
        }
        self.this_period = true;
        let run = self.run.saturating_add(1);
        self.longest_run = self.longest_run.max(run);
        run >= self.limit
    }

    /// Frames lost in all.
    pub fn total(&self) -> u64 {
        self.sampling_lost + self.torque_lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn when_one_frame_is_lost_expect_no_fault_and_the_run_reset_by_a_clean_period() {
        let mut sut = FrameLoss::new(3);
        sut.begin_period();
        assert!(!sut.lost(FrameKind::Sampling));
        sut.begin_period();
        sut.begin_period();
        assert!(!sut.lost(FrameKind::Torque));
        assert_eq!(
            (sut.sampling_lost, sut.torque_lost, sut.longest_run),
            (1, 1, 1)
        );
    }

    #[test]
    fn when_frames_are_lost_in_limit_periods_in_a_row_expect_the_fault_at_the_last() {
        let mut sut = FrameLoss::new(3);
        let mut faults = Vec::new();
        for _ in 0..3 {
            sut.begin_period();
            faults.push(sut.lost(FrameKind::Sampling));
        }
        assert_eq!(faults, [false, false, true]);
        assert_eq!(sut.longest_run, 3);
    }

    #[test]
    fn when_both_frames_of_a_period_are_lost_expect_one_period_counted() {
        let mut sut = FrameLoss::new(2);
        sut.begin_period();
        assert!(!sut.lost(FrameKind::Sampling));
        assert!(!sut.lost(FrameKind::Torque), "the same period");
        sut.begin_period();
        assert!(sut.lost(FrameKind::Torque), "the second period in a row");
        assert_eq!(sut.total(), 3);
    }

    #[test]
    fn when_the_carrier_file_is_missing_expect_the_link_taken_as_up() {
        assert!(Carrier::open("no-such-interface-0").is_up());
    }

    #[test]
    fn when_the_loopback_carrier_is_read_expect_up() {
        // lo reports a carrier on every Linux system with sysfs.
        if Path::new("/sys/class/net/lo/carrier").exists() {
            assert!(Carrier::open("lo").is_up());
        }
    }
}
