//! The plant's watchdog on its own clock, through the real (release) processes: when the
//! plant itself stalls for longer than `plant.watchdog_periods`, the periods it lost are
//! each checked by the watchdog as it catches up, so the torque goes off in period
//! `M + watchdog_periods` (`M`: the period of the last gate torque that arrived before the
//! stall), inside the catch-up. (Before, the catch-up integrated the held torque for every
//! lost period unchecked, and the torques the gate published meanwhile fed the watchdog by
//! their publication stamps when the plant woke: no trip at all.) Asserts on the plant's
//! report, never on timings.

use std::time::Duration;

use delta_core::config::StackConfig;
use delta_tests::{
    Attempt, Supervisor, child_named, conclusive, eventually, send_signal, spawn_with_config,
    unique_instance,
};

/// Only what is not under test is relaxed: the gate's deadline, its silence timeouts beyond
/// the plant's stall (so the gate does not end the run while the plant sleeps); the plant's
/// watchdog keeps its default (30 periods).
const CONFIG: &str = "[safety]\ndeadline_us = 5000\ncontroller_timeout_ms = 500\n\
                      sensor_timeout_ms = 500\nmax_consecutive_misses = 20\n";

/// How long the plant is stopped (SIGSTOP .. SIGCONT): well beyond the 30 ms watchdog.
const STALL: Duration = Duration::from_millis(120);

/// The number after `key` in `text`.
fn number_after(text: &str, key: &str) -> Option<u64> {
    let i = text.find(key)? + key.len();
    text[i..]
        .trim_start()
        .split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

/// Waits until the stack of `sup` runs its controller and plant; the plant's pid.
fn plant_of(sup: &mut Supervisor) -> Option<u32> {
    let pid = sup.pid();
    let mut plant = None;
    eventually(Duration::from_secs(20), || {
        plant = child_named(pid, "plant_sim");
        plant.is_some() && child_named(pid, "controller").is_some()
    });
    plant
}

#[test]
fn when_the_plant_itself_stalls_past_the_watchdog_expect_the_trip_inside_the_catch_up() {
    let w = u64::from(
        StackConfig::from_toml_str(CONFIG, None)
            .expect("the test's config")
            .plant
            .watchdog_periods,
    );
    let stall_periods = STALL.as_millis() as u64; // 1 ms periods
    let line = conclusive("plant-stall", |_| {
        let inst = unique_instance("plant-stall");
        let (mut sup, _cfg) =
            spawn_with_config(&inst, CONFIG, &["--clock", "realtime", "--duration-s", "3"]);
        let Some(plant) = plant_of(&mut sup) else {
            let r = sup.wait_result();
            panic!("the stack did not start: {}", r.stderr);
        };
        std::thread::sleep(Duration::from_millis(1300)); // T0 + 0.3 s
        let running = sup
            .child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)));
        if !running {
            return Attempt::Preempted(format!(
                "the run ended before the stall: {}",
                sup.wait_result().stderr
            ));
        }
        send_signal(plant, libc::SIGSTOP);
        std::thread::sleep(STALL);
        send_signal(plant, libc::SIGCONT);
        let r = sup.wait_result();
        let line = r
            .stderr
            .lines()
            .find(|l| l.contains("plant done"))
            .unwrap_or_else(|| panic!("no plant report in stderr: {}", r.stderr))
            .to_owned();
        Attempt::Conclusive(line)
    });
    let trip = number_after(&line, "watchdog tripped at cycle")
        .unwrap_or_else(|| panic!("the watchdog did not trip after a {STALL:?} stall: {line}"));
    let last = number_after(&line, "last gate torque in cycle").expect("last gate torque");
    // The last gate torque before the stall, then none until the plant woke `stall_periods`
    // later: the trip is the check of a lost period, exactly `w` after it.
    assert_eq!(
        trip,
        last + w,
        "trip vs last gate torque + watchdog_periods: {line}"
    );
    println!(
        "FAULT plant stalled {} ms (SIGSTOP, about cycle 300; watchdog {w} periods): tripped in \
         cycle {trip} = {last} + {w}, inside the {stall_periods} periods the plant caught up",
        STALL.as_millis()
    );
}
