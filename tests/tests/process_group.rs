//! The children of `supervisor run` run in process groups of their own: a terminal's Ctrl-C
//! (SIGINT to the whole foreground process group) reaches only the supervisor, which then
//! stops the run itself: the park, the category-1 stop, and the children end as after a
//! complete run (the plant once it has applied the final torque off), or on its SIGTERM.
//!
//! The observable: each process of the stack logs its end (`plant done`, `controller done`,
//! the recorder's messages written) and, when a signal stopped it, which
//! (`<name>: stopped by SIGTERM (signal 15)`, `delta_rt::signal::stopped_by`); a child that got
//! the terminal's signal would say `stopped by SIGINT`.

use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use delta_tests::{
    TempFile, alive, bin, children_of, eventually, fault_reasons, stack_processes, unique_instance,
};

/// The process group of `pid` (`/proc/<pid>/stat` field 5).
fn pgrp_of(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit(')').next()?;
    // state ppid pgrp ...
    rest.split_whitespace().nth(2)?.parse().ok()
}

#[test]
fn when_the_whole_process_group_gets_sigint_expect_only_the_supervisor_to_get_it_and_children_stopped_by_it()
 {
    let instance = unique_instance("pgrp");
    let log = TempFile::new("pgrp", "mcap");
    let stdout = TempFile::new("pgrp-out", "json");
    let stderr = TempFile::new("pgrp-err", "txt");
    // As a shell starts a job in a terminal: the supervisor leads a process group, the
    // terminal's Ctrl-C goes to that whole group.
    let mut sup = Command::new(bin("supervisor"))
        .args([
            "run",
            "--clock",
            "lockstep",
            "--duration-s",
            delta_tests::LONG_RUN_S,
            "--instance",
            &instance,
            "--record",
            &log.path_str(),
            "--json",
        ])
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(stdout.path()).expect("stdout file"))
        .stderr(std::fs::File::create(stderr.path()).expect("stderr file"))
        .process_group(0)
        .spawn()
        .expect("spawn supervisor");
    let pid = sup.id();
    let started = eventually(Duration::from_secs(20), || children_of(pid).len() >= 3);
    let kids = children_of(pid);
    if !started {
        let _ = sup.kill();
        let _ = sup.wait();
        panic!("the stack's three children did not start: {kids:?}");
    }
    for &k in &kids {
        let g = pgrp_of(k);
        assert!(
            g.is_some_and(|g| g != pid),
            "child {k} is in process group {g:?}, the supervisor's is {pid}"
        );
    }
    // The loops run: the recorder has written their messages (more than its first chunks).
    assert!(
        eventually(Duration::from_secs(20), || std::fs::metadata(log.path())
            .is_ok_and(|m| m.len() > 200_000)),
        "nothing recorded"
    );

    // Ctrl-C: SIGINT to the whole process group of the supervisor.
    // SAFETY: kill(2) with a negative pid: the process group the test created.
    unsafe {
        libc::kill(-(pid as libc::pid_t), libc::SIGINT);
    }
    let start = Instant::now();
    let code = loop {
        if let Ok(Some(st)) = sup.try_wait() {
            break st.code();
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = sup.kill();
            let _ = sup.wait();
            panic!("the supervisor did not end within 30 s of SIGINT");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let err = std::fs::read_to_string(stderr.path()).unwrap_or_default();
    let out = std::fs::read_to_string(stdout.path()).unwrap_or_default();
    assert_eq!(code, Some(130), "stopped by a signal: {err}");
    for k in &kids {
        assert!(
            eventually(Duration::from_secs(5), || !alive(*k)),
            "child {k} left"
        );
    }
    assert!(stack_processes(&instance).is_empty(), "processes left");
    for end in ["plant done:", "controller done:", "messages written to"] {
        assert!(err.contains(end), "no child's end line {end:?}: {err}");
    }
    assert!(
        !err.contains("stopped by SIGINT"),
        "a child got the terminal's SIGINT: {err}"
    );
    // Every child ended cleanly on the supervisor's request.
    let j: serde_json::Value = serde_json::from_str(out.trim()).expect("summary JSON");
    let reasons = fault_reasons(&j);
    assert!(
        !reasons.iter().any(|r| r.ends_with("-failed")),
        "a child did not exit 0: {reasons:?}"
    );
    println!(
        "PGRP: exit {code:?}, faults {reasons:?}; {}",
        err.lines()
            .filter(|l| l.contains("stopped by"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
}
