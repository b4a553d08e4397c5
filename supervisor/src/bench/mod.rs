//! The measurement commands (dedicated binaries' worth of work, pinned, percentiles).
//!
//! - [`jitter`]: `supervisor bench-jitter`, the realtime stack's timing of every stage.
//! - [`baseline`]: the bare loops of `bench-jitter --baseline` (cyclictest-like and the stack's
//!   wake-up method, no stack).
//! - [`ipc`]: `supervisor bench-ipc`, one IPC hop against raw iceoryx2.
//! - [`lockstep`]: `supervisor bench-lockstep`, lockstep throughput against in-process.
pub mod baseline;
pub mod ipc;
pub mod jitter;
pub mod lockstep;
