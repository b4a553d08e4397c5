//! Per-axis unit conversions between the drive's units and the joint's, pure.
//!
//! - Position: `position actual` (0x6064) in encoder counts of the motor,
//!   `q_rad = direction * counts * 2 pi / (counts_per_rev * gear_ratio) + zero_offset_rad`.
//!   `gear_ratio` is motor revolutions per joint revolution; `direction` is +1 or -1.
//! - Velocity: `velocity actual` (0x606C) in counts per second (the drive's velocity unit
//!   must be set to it), converted by the same scale without the offset.
//! - Torque: the drive's torque (target 0x6071, actual 0x6077) is in per mille of the motor's
//!   rated torque (0x6076, mN m). Joint torque = motor torque * gear_ratio * direction (an
//!   ideal gearbox). The target is rounded to the nearest per mille (half away from zero),
//!   then clamped to +-`max_torque_permille` (0x6072): one step is `rated / 1000` of motor
//!   torque, so the applied torque is within half a step of the command below the clamp. A
//!   non-finite command gives 0.

use core::f64::consts::TAU;

/// The scale of one axis (from `[hardware.ethercat]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisScale {
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// Motor revolutions per joint revolution.
    pub gear_ratio: f64,
    /// +1 or -1: the sign of joint motion per positive count.
    pub direction: i8,
    /// Joint angle at zero counts, rad.
    pub zero_offset_rad: f64,
    /// Rated motor torque (0x6076), mN m.
    pub rated_torque_mnm: u32,
    /// Maximum torque (0x6072), per mille of rated.
    pub max_torque_permille: u16,
}

impl AxisScale {
    /// The scale of the axis `a` of `[hardware.ethercat]`.
    pub fn of(a: &delta_core::config::EthercatAxisConfig) -> Self {
        Self {
            counts_per_rev: a.counts_per_rev,
            gear_ratio: a.gear_ratio,
            direction: a.direction,
            zero_offset_rad: a.zero_offset_rad,
            rated_torque_mnm: a.rated_torque_mnm,
            max_torque_permille: a.max_torque_permille,
        }
    }

    fn dir(&self) -> f64 {
        if self.direction < 0 { -1.0 } else { 1.0 }
    }

    /// Joint radians per count.
    pub fn rad_per_count(&self) -> f64 {
        TAU / (f64::from(self.counts_per_rev) * self.gear_ratio)
    }

    /// The joint angle at `counts`, rad.
    pub fn counts_to_rad(&self, counts: i32) -> f64 {
        self.dir() * f64::from(counts) * self.rad_per_count() + self.zero_offset_rad
    }

    /// The counts at joint angle `q_rad` (nearest; saturated to `i32`).
    pub fn rad_to_counts(&self, q_rad: f64) -> i32 {
        let c = ((q_rad - self.zero_offset_rad) / self.rad_per_count() * self.dir()).round();
        if c.is_nan() {
            0
        } else {
            c.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        }
    }

    /// The joint velocity at `counts_per_s`, rad/s.
    pub fn velocity_to_radps(&self, counts_per_s: i32) -> f64 {
        self.dir() * f64::from(counts_per_s) * self.rad_per_count()
    }

    /// The joint velocity as counts per second (nearest; saturated).
    pub fn radps_to_velocity(&self, qd_radps: f64) -> i32 {
        let c = (qd_radps / self.rad_per_count() * self.dir()).round();
        if c.is_nan() {
            0
        } else {
            c.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        }
    }

    /// Joint N m per per mille of rated motor torque.
    pub fn nm_per_permille(&self) -> f64 {
        f64::from(self.rated_torque_mnm) * 1e-6 * self.gear_ratio
    }

    /// The largest joint torque the drive applies (`max_torque_permille`), N m.
    pub fn max_joint_torque_nm(&self) -> f64 {
        f64::from(self.max_torque_permille) * self.nm_per_permille()
    }

    /// The target torque (0x6071) for joint torque `tau_nm`: rounded, clamped (module docs).
    pub fn nm_to_permille(&self, tau_nm: f64) -> i16 {
        if !tau_nm.is_finite() {
            return 0;
        }
        let max = f64::from(self.max_torque_permille.min(i16::MAX as u16));
        (self.dir() * tau_nm / self.nm_per_permille())
            .round()
            .clamp(-max, max) as i16
    }

    /// The joint torque of a drive torque (0x6077 or 0x6071) in per mille, N m.
    pub fn permille_to_nm(&self, permille: i16) -> f64 {
        self.dir() * f64::from(permille) * self.nm_per_permille()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn scale() -> impl Strategy<Value = AxisScale> {
        (
            prop_oneof![
                Just(4096u32),
                Just(1 << 17),
                Just(1 << 20),
                1u32..=(1 << 24)
            ],
            0.5f64..200.0,
            prop_oneof![Just(1i8), Just(-1i8)],
            -3.2f64..3.2,
            1u32..100_000,
            1u16..=5000,
        )
            .prop_map(|(c, g, d, o, r, m)| AxisScale {
                counts_per_rev: c,
                gear_ratio: g,
                direction: d,
                zero_offset_rad: o,
                rated_torque_mnm: r,
                max_torque_permille: m,
            })
    }

    fn example() -> AxisScale {
        AxisScale {
            counts_per_rev: 1 << 20,
            gear_ratio: 10.0,
            direction: -1,
            zero_offset_rad: 0.5,
            rated_torque_mnm: 1270,
            max_torque_permille: 3000,
        }
    }

    #[test]
    fn when_one_joint_revolution_of_counts_expect_tau_radians_signed_by_direction() {
        let s = example();
        let rev = (s.counts_per_rev as f64 * s.gear_ratio) as i32;
        assert!((s.counts_to_rad(rev) - (0.5 - TAU)).abs() < 1e-12);
        assert_eq!(s.counts_to_rad(0), 0.5);
        assert_eq!(s.rad_to_counts(0.5), 0);
    }

    #[test]
    fn when_converting_torque_expect_per_mille_of_rated_through_the_gear() {
        let s = example();
        // 1 per mille = 1.27 mN m motor = 12.7 mN m joint; direction -1.
        assert_eq!(s.nm_to_permille(0.127), -10);
        assert_eq!(s.nm_to_permille(0.0127 * 2.5), -3, "half away from zero");
        assert_eq!(s.nm_to_permille(1e9), -3000, "clamped to 0x6072");
        assert_eq!(s.nm_to_permille(-1e9), 3000);
        assert_eq!(s.nm_to_permille(f64::NAN), 0);
        assert_eq!(s.nm_to_permille(f64::INFINITY), 0);
        assert!((s.max_joint_torque_nm() - 38.1).abs() < 1e-9);
        assert!((s.permille_to_nm(-10) - 0.127).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn counts_survive_the_round_trip_through_radians(s in scale(), c in -(1i32 << 28)..(1 << 28)) {
            prop_assert_eq!(s.rad_to_counts(s.counts_to_rad(c)), c);
        }

        #[test]
        fn radians_come_back_within_half_a_count(s in scale(), q in -4.0f64..4.0) {
            // Within the counts an i32 holds (beyond, the counts saturate).
            prop_assume!(((q - s.zero_offset_rad) / s.rad_per_count()).abs() < f64::from(i32::MAX));
            let back = s.counts_to_rad(s.rad_to_counts(q));
            prop_assert!((back - q).abs() <= 0.5 * s.rad_per_count() * (1.0 + 1e-9));
        }

        #[test]
        fn velocity_survives_the_round_trip(s in scale(), v in -(1i32 << 26)..(1 << 26)) {
            prop_assert_eq!(s.radps_to_velocity(s.velocity_to_radps(v)), v);
        }

        #[test]
        fn torque_is_clamped_and_within_half_a_step_below_the_clamp(s in scale(), tau in -1e4f64..1e4) {
            let p = s.nm_to_permille(tau);
            prop_assert!(i32::from(p).unsigned_abs() <= u32::from(s.max_torque_permille));
            let applied = s.permille_to_nm(p);
            if tau.abs() <= s.max_joint_torque_nm() {
                prop_assert!((applied - tau).abs() <= 0.5 * s.nm_per_permille() * (1.0 + 1e-9));
            } else {
                prop_assert_eq!(applied, s.max_joint_torque_nm().copysign(tau));
            }
            // Never the opposite sign of the command.
            prop_assert!(applied * tau >= 0.0);
        }

        #[test]
        fn per_mille_survives_the_round_trip(s in scale(), p in -5000i16..=5000) {
            let p = p.clamp(-(s.max_torque_permille as i16), s.max_torque_permille as i16);
            prop_assert_eq!(s.nm_to_permille(s.permille_to_nm(p)), p);
        }
    }
}
