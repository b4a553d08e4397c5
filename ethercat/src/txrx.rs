//! The EtherCAT frame pump: one thread that puts on the wire the frames ethercrab queues and
//! hands ethercrab the replies, on a raw `AF_PACKET` socket bound to the interface.
//!
//! Ours rather than `ethercrab::std::tx_rx_task` (or its io_uring twin): those end on the
//! first reply they cannot match, such as a reply that arrives after its frame timed out
//! (ethercrab issue #293), and every later frame of the run is then lost: one late reply
//! turned a whole run into lost frames (seen in CI on the virtual drives). Here a reply that
//! matches no frame in flight is counted ([`TxRxCounters::stray_replies`]) and dropped; the
//! frame it answered was already reported lost by its sender (`fault::FRAME_LOST`, or a
//! resend at start-up). A failed send is counted and retried on the next turn.
//!
//! After start-up the loop does not allocate: the receive buffer is its own, the waker (an
//! eventfd the frame senders write) was made once, and re-registering it clones an `Arc`.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Wake, Waker};

use ethercrab::{PduRx, PduTx, ReceiveAction};

/// EtherCAT's EtherType.
const ETHERTYPE_ETHERCAT: u16 = 0x88A4;
/// `PACKET_IGNORE_OUTGOING` (linux/if_packet.h, Linux 4.20): the socket does not see its own
/// frames (ethercrab would ignore them by source address anyway).
const PACKET_IGNORE_OUTGOING: libc::c_int = 23;
/// An Ethernet frame with the largest EtherCAT payload (1500 + header + VLAN + FCS).
const FRAME_BUF_LEN: usize = 1536;
/// How long the pump sleeps when nothing happens before it looks at the exit flag again, ms.
const IDLE_POLL_MS: libc::c_int = 10;

/// What the pump saw, read by the plant for its exit line.
#[derive(Debug, Default)]
pub struct TxRxCounters {
    /// Frames put on the wire.
    pub sent: AtomicU64,
    /// Replies handed to ethercrab.
    pub received: AtomicU64,
    /// Replies that matched no frame in flight (late, after their frame timed out), dropped.
    pub stray_replies: AtomicU64,
    /// Sends that failed (retried on the next turn).
    pub send_errors: AtomicU64,
    /// Replies by round trip (send to receive, on this thread): at most
    /// [`ROUND_TRIP_BOUNDS_US`]`[i]` us in bucket `i`, longer in the last.
    pub round_trip: [AtomicU64; ROUND_TRIP_BUCKETS],
    /// The longest round trip, ns.
    pub max_round_trip_ns: AtomicU64,
}

/// Upper bounds of the round-trip buckets but the last, us.
pub const ROUND_TRIP_BOUNDS_US: [u64; ROUND_TRIP_BUCKETS - 1] = [250, 1_000, 2_000, 5_000, 20_000];
/// How many round-trip buckets [`TxRxCounters::round_trip`] has.
pub const ROUND_TRIP_BUCKETS: usize = 6;

/// Offset of the first PDU's index byte in a frame (Ethernet header 14, EtherCAT header 2,
/// command 1): the reply carries the index of its request.
const PDU_INDEX_OFFSET: usize = 17;

impl TxRxCounters {
    /// What the pump saw, for a log line or an error message.
    pub fn summary(&self) -> String {
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let mut hist = String::new();
        for (i, n) in self.round_trip.iter().enumerate() {
            let label = match ROUND_TRIP_BOUNDS_US.get(i) {
                Some(b) => format!("<={b}us"),
                None => format!(">{}us", ROUND_TRIP_BOUNDS_US[i - 1]),
            };
            hist.push_str(&format!(" {label} {}", r(n)));
        }
        format!(
            "frames sent {}, replies {}, late replies dropped {}, failed sends {}; round trips{}, \
             longest {} us",
            r(&self.sent),
            r(&self.received),
            r(&self.stray_replies),
            r(&self.send_errors),
            hist,
            r(&self.max_round_trip_ns) / 1000,
        )
    }

    fn count_round_trip(&self, ns: u64) {
        let us = ns / 1000;
        let i = ROUND_TRIP_BOUNDS_US
            .iter()
            .position(|b| us <= *b)
            .unwrap_or(ROUND_TRIP_BUCKETS - 1);
        self.round_trip[i].fetch_add(1, Ordering::Relaxed);
        self.max_round_trip_ns.fetch_max(ns, Ordering::Relaxed);
    }
}

/// The pump's counters (one pump per process: ethercrab's storage splits once).
pub static COUNTERS: TxRxCounters = TxRxCounters {
    sent: AtomicU64::new(0),
    received: AtomicU64::new(0),
    stray_replies: AtomicU64::new(0),
    send_errors: AtomicU64::new(0),
    round_trip: [const { AtomicU64::new(0) }; ROUND_TRIP_BUCKETS],
    max_round_trip_ns: AtomicU64::new(0),
};

/// The raw socket and the wake-up eventfd of a pump, opened before its thread starts.
#[derive(Debug)]
pub struct Pump {
    socket: OwnedFd,
    wake: Arc<EventFdWaker>,
}

#[derive(Debug)]
struct EventFdWaker(OwnedFd);

impl Wake for EventFdWaker {
    fn wake(self: Arc<Self>) {
        self.wake_by_ref();
    }

    fn wake_by_ref(self: &Arc<Self>) {
        let one: u64 = 1;
        // SAFETY: writes 8 bytes from a live u64 to our eventfd (non-blocking: a full counter
        // means a wake-up is already pending).
        unsafe {
            libc::write(
                self.0.as_raw_fd(),
                (&raw const one).cast::<libc::c_void>(),
                8,
            )
        };
    }
}

fn check(rc: libc::c_int) -> io::Result<libc::c_int> {
    if rc < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(rc)
    }
}

impl Pump {
    /// Opens the raw socket on `interface` (root or CAP_NET_RAW) and the eventfd.
    pub fn open(interface: &str) -> io::Result<Self> {
        let name = std::ffi::CString::new(interface)
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "interface name"))?;
        // SAFETY: a valid C string.
        let ifindex = unsafe { libc::if_nametoindex(name.as_ptr()) };
        if ifindex == 0 {
            return Err(io::Error::last_os_error());
        }
        let proto = ETHERTYPE_ETHERCAT.to_be();
        // SAFETY: plain socket(2); the descriptor is owned right away.
        let socket = unsafe {
            OwnedFd::from_raw_fd(check(libc::socket(
                libc::AF_PACKET,
                libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
                i32::from(proto),
            ))?)
        };
        let addr = libc::sockaddr_ll {
            sll_family: libc::AF_PACKET as u16,
            sll_protocol: proto,
            sll_ifindex: ifindex as i32,
            sll_hatype: 0,
            sll_pkttype: 0,
            sll_halen: 0,
            sll_addr: [0; 8],
        };
        // SAFETY: binds our socket to a fully initialised sockaddr_ll of the right length.
        check(unsafe {
            libc::bind(
                socket.as_raw_fd(),
                (&raw const addr).cast::<libc::sockaddr>(),
                std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t,
            )
        })?;
        let on: libc::c_int = 1;
        // SAFETY: an int option on our socket. Best effort: older kernels lack it.
        unsafe {
            libc::setsockopt(
                socket.as_raw_fd(),
                libc::SOL_PACKET,
                PACKET_IGNORE_OUTGOING,
                (&raw const on).cast::<libc::c_void>(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        // SAFETY: plain eventfd(2); owned right away.
        let efd = unsafe {
            OwnedFd::from_raw_fd(check(libc::eventfd(
                0,
                libc::EFD_NONBLOCK | libc::EFD_CLOEXEC,
            ))?)
        };
        Ok(Self {
            socket,
            wake: Arc::new(EventFdWaker(efd)),
        })
    }

    /// Runs the pump until ethercrab asks it to exit (`MainDevice::release_all`).
    pub fn run(self, mut tx: PduTx<'static>, mut rx: PduRx<'static>) {
        let waker = Waker::from(Arc::clone(&self.wake));
        let sock = self.socket.as_raw_fd();
        let efd = self.wake.0.as_raw_fd();
        let mut buf = [0u8; FRAME_BUF_LEN];
        // When the frame of each PDU index was last sent (CLOCK_MONOTONIC ns, 0: none).
        let mut sent_at_ns = [0u64; 256];
        loop {
            // Register before looking for frames: a frame queued after the look wakes us.
            tx.replace_waker(&waker);
            if tx.should_exit() {
                return;
            }
            while let Some(frame) = tx.next_sendable_frame() {
                let sent = frame.send_blocking(|data| {
                    // SAFETY: sends `data` (live for the call) on our socket.
                    let n = unsafe {
                        libc::send(sock, data.as_ptr().cast::<libc::c_void>(), data.len(), 0)
                    };
                    if let Some(i) = data.get(PDU_INDEX_OFFSET) {
                        sent_at_ns[usize::from(*i)] = delta_rt::clock::monotonic_ns();
                    }
                    usize::try_from(n).map_err(|_| ethercrab::error::Error::SendFrame)
                });
                if sent.is_ok() {
                    COUNTERS.sent.fetch_add(1, Ordering::Relaxed);
                } else {
                    // The frame is sendable again; retried on the next turn, not spun on.
                    COUNTERS.send_errors.fetch_add(1, Ordering::Relaxed);
                    break;
                }
            }
            let mut fds = [
                libc::pollfd {
                    fd: sock,
                    events: libc::POLLIN,
                    revents: 0,
                },
                libc::pollfd {
                    fd: efd,
                    events: libc::POLLIN,
                    revents: 0,
                },
            ];
            // SAFETY: two initialised pollfds.
            unsafe { libc::poll(fds.as_mut_ptr(), 2, IDLE_POLL_MS) };
            if fds[1].revents & libc::POLLIN != 0 {
                let mut count = 0u64;
                // SAFETY: reads 8 bytes into a live u64 (drains the eventfd).
                unsafe { libc::read(efd, (&raw mut count).cast::<libc::c_void>(), 8) };
            }
            if fds[0].revents & libc::POLLIN != 0 {
                loop {
                    // SAFETY: receives into our buffer, at most its length.
                    let n = unsafe {
                        libc::recv(
                            sock,
                            buf.as_mut_ptr().cast::<libc::c_void>(),
                            buf.len(),
                            libc::MSG_DONTWAIT,
                        )
                    };
                    let Ok(n) = usize::try_from(n) else { break };
                    if let Some(i) = buf[..n].get(PDU_INDEX_OFFSET) {
                        let sent = std::mem::take(&mut sent_at_ns[usize::from(*i)]);
                        if sent != 0 {
                            COUNTERS.count_round_trip(
                                delta_rt::clock::monotonic_ns().saturating_sub(sent),
                            );
                        }
                    }
                    match rx.receive_frame(&buf[..n]) {
                        Ok(ReceiveAction::Processed) => {
                            COUNTERS.received.fetch_add(1, Ordering::Relaxed);
                        }
                        Ok(_) => {}
                        Err(_) => {
                            COUNTERS.stray_replies.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }
        }
    }
}
