//! The properties the fuzz targets hold the stack's input parsers to (issue 23).
//!
//! Each function takes one input as bytes, runs it through the real parsing path and panics
//! when a property fails; it is the body of one cargo-fuzz target (`fuzz/fuzz_targets/`), and
//! `tests/tests/fuzz_corpus.rs` runs every committed seed (`fuzz/corpus/<target>/`) and every
//! crash found so far (`fuzz/regressions/<target>/`) through it as a normal test. Beyond these
//! asserts the fuzzer itself checks that nothing panics (an arithmetic overflow included: fuzz
//! builds keep debug assertions), hangs (`-timeout`) or grows without bound (`-rss_limit_mb`).
//!
//! | target | input | path | property |
//! | --- | --- | --- | --- |
//! | `config_toml` | a TOML file | `StackConfig::from_toml_str` (what `--config` reads) | an error names its origin; a configuration that loads writes back and reads again the same |
//! | `mcap_report` | an MCAP file | `recorder report`'s reading, the report and its text and JSON | an error names the file, and the byte offset when the file is cut or damaged |
//! | `mcap_recover` | an MCAP file | `recorder recover` into memory | an error names the file; what it writes has every message it says and passes `report`'s index checks |
//! | `mcap_replay` | an MCAP file | `supervisor replay` (reading, configuration, the in-process replay) | an error has a message |
//! | `virtual_drive_frames` | EtherCAT frames, each a little-endian `u16` length and its bytes | the virtual drives' `Bus::process` (datagrams, registers, SII, mailbox, process data) | no panic, the frame's length kept |
//! | `motion_path` | a waypoint path file (CSV) | `delta_core::motion::path_file::parse`, the workspace check, the planner, a few samples | an error has a message naming the line (but for an empty or too short file); a parsed path keeps the rules (2 to 10 000 points, finite, no repeat) and its lines in order; a path inside the workspace plans |
//! | `ethercat_replies` | replies to the master's datagrams | ethercrab's `PduRx::receive_frame` (what the driver's frame pump calls on each received frame) with a datagram in flight, and the driver's decoding of the process data | no panic; a reply is taken or refused |

use std::io::Cursor;

use delta_core::config::StackConfig;

/// The name the fuzzed files go by in messages.
pub const FILE: &str = "fuzz-input.mcap";

/// The origin the fuzzed configurations go by in messages.
pub const CONFIG_ORIGIN: &str = "fuzz-input.toml";

/// Largest input the targets are run with, bytes (CI passes it as `-max_len`).
pub const MAX_LEN: usize = 1 << 20;

/// The waypoint path file (`supervisor run --path FILE`): the parser, the workspace check,
/// then the planner and a few samples of the planned path.
pub fn motion_path(data: &[u8]) {
    use delta_core::config::{MAX_WAYPOINTS, MotionConfig, check_waypoints};
    use delta_core::motion::path_file::{self, PathFileError};
    use delta_core::motion::{Motion, PathKind, PathLimits, PlannedPath};
    use delta_core::params::RobotParams;

    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let file = match path_file::parse(text) {
        Ok(file) => file,
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.is_empty(), "an error without a message");
            if !matches!(e, PathFileError::Empty | PathFileError::TooFew { .. }) {
                assert!(msg.starts_with("line "), "an error naming no line: {msg}");
            }
            return;
        }
    };
    let n = file.waypoints.len();
    assert!((2..=MAX_WAYPOINTS).contains(&n), "a path of {n} points");
    assert_eq!(file.lines.len(), n, "a line for every point");
    assert!(
        file.lines.windows(2).all(|w| w[0] < w[1]),
        "the points' lines out of order"
    );
    if let Err(e) = check_waypoints(&file.waypoints) {
        panic!("a parsed path breaks the configuration's rules: {e}");
    }
    let robot = RobotParams::paper();
    if let Err(e) = file.check_workspace(&robot) {
        let msg = e.to_string();
        assert!(msg.starts_with("line "), "an error naming no line: {msg}");
        return;
    }
    let limits = PathLimits::from_config(&MotionConfig::default());
    let path = PlannedPath::plan(PathKind::Waypoints, &file.waypoints, &limits, &robot, 1)
        .unwrap_or_else(|e| panic!("a path inside the workspace does not plan: {e}"));
    let d = path.duration_s();
    assert!(d.is_finite() && d > 0.0, "a duration of {d} s");
    let motion = Motion::Path(path);
    for k in 0..=16 {
        let t = d * f64::from(k) / 16.0;
        // Between two points inside the workspace the line may leave it: an error, not a
        // panic, and never a NaN.
        if let Ok(j) = motion.joint(t) {
            assert!(
                j.q_rad
                    .iter()
                    .chain(j.qdd_radps2.iter())
                    .all(|v| v.is_finite())
            );
        }
        assert!(motion.next_rest_s(t) >= t);
    }
}

/// The TOML configuration.
pub fn config_toml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match StackConfig::from_toml_str(text, Some(CONFIG_ORIGIN)) {
        Ok(cfg) => {
            let written = cfg.to_toml_string();
            let again = StackConfig::from_toml_str(&written, Some("written back"))
                .unwrap_or_else(|e| panic!("a loaded configuration does not read back: {e}"));
            assert_eq!(
                again.to_toml_string(),
                written,
                "a loaded configuration reads back different"
            );
            let _ = cfg.cycles();
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.is_empty(), "an error without a message");
        }
    }
}

/// Checks the message of an error of reading [`FILE`].
fn assert_names_the_file(e: &recorder::reader::ReadError) {
    use recorder::reader::ReadError;
    let msg = e.to_string();
    assert!(
        msg.contains(FILE),
        "the error does not name the file: {msg}"
    );
    if matches!(e, ReadError::Truncated { .. } | ReadError::Corrupt { .. }) {
        assert!(
            msg.contains("byte offset"),
            "the error does not name the offset: {msg}"
        );
    }
}

/// `recorder report`'s reading and report.
pub fn mcap_report(data: &[u8]) {
    use recorder::{reader, report};
    match reader::read_log_bytes(FILE, data) {
        Ok(c) => {
            let r = report::build_report(FILE, &c);
            let _ = report::render_text(&r);
            serde_json::to_string(&r).expect("the report as JSON");
            let _ = report::torque_limit_nm(&c);
        }
        Err(e) => assert_names_the_file(&e),
    }
    match reader::read_log_lenient_bytes(FILE, data) {
        Ok(c) => {
            let _ = report::render_text(&report::build_report(FILE, &c));
        }
        Err(e) => assert_names_the_file(&e),
    }
}

/// `recorder recover`.
pub fn mcap_recover(data: &[u8]) {
    let mut out = Cursor::new(Vec::new());
    match recorder::recover::recover_bytes(FILE, data, &mut out) {
        Ok(s) => {
            let bytes = out.into_inner();
            let problems = recorder::reader::index_problems(&bytes);
            assert!(
                problems.is_empty(),
                "recover wrote a file that fails report's index checks: {problems:?}"
            );
            let mut messages = 0u64;
            for m in mcap::MessageStream::new(&bytes).expect("recover wrote an MCAP file") {
                m.expect("every message of the recovered file reads");
                messages += 1;
            }
            assert_eq!(messages, s.messages, "recover says it saved {}", s.messages);
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.contains(FILE),
                "the error does not name the file: {msg}"
            );
        }
    }
}

/// `supervisor replay`, in process.
pub fn mcap_replay(data: &[u8]) {
    match supervisor::tools::replay::replay_bytes(FILE, data) {
        Ok(r) => {
            serde_json::to_string(&r).expect("the replay report as JSON");
            let _ = supervisor::tools::replay::render_text(&r);
        }
        Err(e) => assert!(!e.to_string().is_empty(), "an error without a message"),
    }
}

/// Splits `data` into frames: each a little-endian `u16` length and that many bytes (the
/// last one cut short if the data ends first).
pub fn frames(data: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut rest = data;
    std::iter::from_fn(move || {
        if rest.len() < 2 {
            return None;
        }
        let n = usize::from(u16::from_le_bytes([rest[0], rest[1]]));
        let end = (2 + n).min(rest.len());
        let frame = &rest[2..end];
        rest = &rest[end..];
        Some(frame)
    })
}

/// Encodes frames the way [`frames`] reads them (seeds).
pub fn encode_frames<'a>(frames: impl IntoIterator<Item = &'a [u8]>) -> Vec<u8> {
    let mut out = Vec::new();
    for f in frames {
        let n = u16::try_from(f.len()).expect("a frame fits in u16");
        out.extend_from_slice(&n.to_le_bytes());
        out.extend_from_slice(f);
    }
    out
}

/// The virtual drives (three, with the simulated robot) processing the master's frames.
pub fn virtual_drive_frames(data: &[u8]) {
    use virtual_drive::Bus;
    let mut bus = Bus::with_robot(&StackConfig::default());
    for frame in frames(data).take(4096) {
        let mut f = frame.to_vec();
        let _ = bus.process(&mut f);
        assert_eq!(f.len(), frame.len(), "a frame changed its length");
    }
}

pub use ethercat::{ethercat_replies, init_frames};

mod ethercat {
    use std::sync::{Mutex, OnceLock};
    use std::task::{Context, Waker};
    use std::time::Duration;

    use ethercrab::{Command, MainDevice, MainDeviceConfig, PduRx, PduStorage, PduTx, Timeouts};

    /// Frames in flight at once and bytes per frame: as the driver's (`plant_sim`).
    const FRAMES: usize = 16;
    const FRAME_BYTES: usize = PduStorage::element_size(1100);

    static STORAGE: PduStorage<FRAMES, FRAME_BYTES> = PduStorage::new();

    struct Master {
        tx: PduTx<'static>,
        rx: PduRx<'static>,
        md: &'static MainDevice<'static>,
    }

    fn master() -> &'static Mutex<Master> {
        static M: OnceLock<Mutex<Master>> = OnceLock::new();
        M.get_or_init(|| {
            let (tx, rx, pdu_loop) = STORAGE.try_split().expect("the one split");
            let md = Box::leak(Box::new(MainDevice::new(
                pdu_loop,
                // Short enough that a refused reply costs little, long enough for this
                // process to be descheduled between a frame and its reply on a loaded machine;
                // the polls of the EEPROM's and the mailbox's busy bits 200 us apart (the
                // virtual drives keep their busy bits for a time, like an ESC).
                Timeouts {
                    pdu: Duration::from_millis(20),
                    eeprom: Duration::from_millis(100),
                    state_transition: Duration::from_millis(500),
                    mailbox_echo: Duration::from_millis(100),
                    mailbox_response: Duration::from_millis(100),
                    wait_loop_delay: Duration::from_micros(200),
                },
                MainDeviceConfig::default(),
            )));
            Mutex::new(Master { tx, rx, md })
        })
    }

    /// Most frames one input makes the master send (a bound on one run of the target).
    const MAX_FRAMES_PER_INPUT: usize = 50_000;

    /// The master's replies, fuzzed. An input whose first byte has its top bit set runs the
    /// master's whole start-up against three virtual drives (`init_single_group`: discovery,
    /// addresses, the SII EEPROM, the mailboxes; then one CoE SDO read of each drive's device
    /// type through its mailbox), each reply being the drives' answer with the next piece of
    /// the input laid over it ([`overlay`]). Any other input sends single datagrams
    /// ([`datagrams`]).
    pub fn ethercat_replies(data: &[u8]) {
        match data.split_first() {
            Some((first, rest)) if first & 0x80 != 0 => {
                let _ = start_up(rest, None);
            }
            _ => datagrams(data),
        }
    }

    /// The frames the master sends in a clean start-up against three virtual drives (the
    /// seeds of `virtual_drive_frames`).
    pub fn init_frames() -> Vec<Vec<u8>> {
        let mut frames = Vec::new();
        let r = start_up(&[], Some(&mut frames));
        assert_eq!(
            r,
            Ok(()),
            "a clean start-up against the virtual drives failed"
        );
        frames
    }

    /// Lays the next piece of `rest` over `reply`: 3 bytes (where, as a u16 offset modulo the
    /// reply's length, and how many bytes follow), then those bytes, XORed in.
    fn overlay(reply: &mut [u8], rest: &mut &[u8]) {
        if rest.len() < 3 || reply.is_empty() {
            return;
        }
        let at = usize::from(u16::from_le_bytes([rest[0], rest[1]])) % reply.len();
        let n = usize::from(rest[2]).min(rest.len() - 3);
        for (b, o) in reply.iter_mut().skip(at).zip(&rest[3..3 + n]) {
            *b ^= *o;
        }
        *rest = &rest[3 + n..];
    }

    /// Runs the master's start-up (and an SDO read of each drive) against virtual drives,
    /// replies overlaid with `data`; records the frames sent in `record`. `Ok` when it
    /// completed without an error.
    fn start_up(data: &[u8], mut record: Option<&mut Vec<Vec<u8>>>) -> Result<(), String> {
        let mut guard = master().lock().unwrap_or_else(|p| p.into_inner());
        let m = &mut *guard;
        let md = m.md;
        let mut bus = virtual_drive::Bus::new(3);
        let mut rest = data;
        let mut cx = Context::from_waker(Waker::noop());
        let mut fut = std::pin::pin!(async move {
            let group = md
                .init_single_group::<4, 64>(ethercrab::std::ethercat_now)
                .await
                .map_err(|e| format!("start-up: {e:?}"))?;
            for sd in group.iter(md) {
                let ty = sd
                    .sdo_read::<u32>(0x1000, 0)
                    .await
                    .map_err(|e| format!("SDO 0x1000: {e:?}"))?;
                let _ = ethercat::cia402::State::from_statusword(ty as u16);
            }
            Ok::<(), String>(())
        });
        let started = std::time::Instant::now();
        let mut sent_frames = 0usize;
        loop {
            if let std::task::Poll::Ready(r) = fut.as_mut().poll(&mut cx) {
                return r;
            }
            let mut sent = Vec::new();
            while let Some(frame) = m.tx.next_sendable_frame() {
                let _ = frame.send_blocking(|d| {
                    sent.push(d.to_vec());
                    Ok(d.len())
                });
            }
            if sent.is_empty() {
                // A timer runs (a refused reply): let it expire, within a bound.
                if started.elapsed() > Duration::from_secs(2) {
                    return Err("no frame for 2 s".into());
                }
                std::thread::yield_now();
                continue;
            }
            for s in sent {
                sent_frames += 1;
                let mut reply = s.clone();
                if let Some(r) = record.as_deref_mut() {
                    r.push(s);
                }
                let _ = bus.process(&mut reply);
                overlay(&mut reply, &mut rest);
                let _ = m.rx.receive_frame(&reply);
            }
            if sent_frames > MAX_FRAMES_PER_INPUT {
                return Err(format!("more than {MAX_FRAMES_PER_INPUT} frames"));
            }
        }
    }

    /// Single datagrams: each round takes 5 bytes of the input (the datagram: its command,
    /// its register, whether the reply is the input's raw bytes or the virtual drives' answer
    /// with them XORed in, and how many bytes follow), queues the datagram, takes the frame
    /// the master sends, answers it and hands the answer to `receive_frame`, then polls the
    /// datagram's future once more (taken, refused, or dropped pending: its frame is freed).
    fn datagrams(data: &[u8]) {
        let mut guard = master().lock().unwrap_or_else(|p| p.into_inner());
        let m = &mut *guard;
        let mut bus = virtual_drive::Bus::new(3);
        let mut rest = data;
        let mut cx = Context::from_waker(Waker::noop());
        while rest.len() >= 5 {
            let (head, tail) = rest.split_at(5);
            let reply_len = usize::from(u16::from_le_bytes([head[3], head[4]]));
            let (overlay, tail) = tail.split_at(reply_len.min(tail.len()));
            rest = tail;
            let register = u16::from_le_bytes([head[1], 0x01]);
            let md = m.md;
            let mut fut: std::pin::Pin<Box<dyn Future<Output = bool>>> = match head[0] % 4 {
                0 => {
                    Box::pin(async move { Command::brd(register).receive::<u16>(md).await.is_ok() })
                }
                1 => Box::pin(async move {
                    Command::fprd(0x1000, register)
                        .receive::<[u8; 12]>(md)
                        .await
                        .is_ok()
                }),
                2 => Box::pin(async move {
                    Command::fpwr(0x1001, register)
                        .send_receive::<u32>(md, 0x1234_5678u32)
                        .await
                        .is_ok()
                }),
                _ => Box::pin(async move {
                    Command::lrw(0)
                        .send_receive_slice(md, &[0u8; 36])
                        .await
                        .map(|r| {
                            // The driver's decoding of the drives' inputs (its own
                            // mapping's layout).
                            let layout = ethercat::pdo::ProcessLayout::standard();
                            for drive in r.chunks(layout.in_len.max(1)) {
                                if let Some(i) = layout.decode(drive) {
                                    let _ = ethercat::cia402::State::from_statusword(i.statusword);
                                }
                            }
                        })
                        .is_ok()
                }),
            };
            if fut.as_mut().poll(&mut cx).is_ready() {
                continue;
            }
            let mut sent = Vec::new();
            while let Some(frame) = m.tx.next_sendable_frame() {
                let _ = frame.send_blocking(|d| {
                    sent = d.to_vec();
                    Ok(d.len())
                });
            }
            if sent.is_empty() {
                continue;
            }
            let reply = if head[2] & 1 == 0 {
                overlay.to_vec()
            } else {
                let mut r = sent.clone();
                let _ = bus.process(&mut r);
                let at = usize::from(head[2] >> 1) % r.len().max(1);
                for (b, o) in r.iter_mut().skip(at).zip(overlay) {
                    *b ^= *o;
                }
                r
            };
            let _ = m.rx.receive_frame(&reply);
            let _ = fut.as_mut().poll(&mut cx);
        }
    }
}
