//! delta_rt: the process runtime of delta-rt, what every process of the stack runs on top of
//! the IPC contract (`delta_ipc`), and what a driver that wants only the contract does not
//! need.
//!
//! - [`child`], [`child_report`]: the shared entry of the child processes (`controller`,
//!   `plant_sim`: arguments, logging, configuration, stop handler, real-time set-up, the loop
//!   of the configured clock) and the end-of-run report they leave for the supervisor.
//! - [`instance_lock`]: one stack per instance name (an exclusive `flock` held by every process
//!   of the stack, handed from the supervisor to its children as an open descriptor).
//! - [`rt`]: SCHED_FIFO, core pinning, `mlockall`, `/dev/cpu_dma_latency`.
//! - [`clock`]: the monotonic clock and absolute sleeping (sleep-then-spin).
//! - [`signal`]: SIGINT/SIGTERM into the contract's stop flag.
//! - [`alloc_count`]: the counting global allocator of the allocation tests.
//! - [`timing`]: the preallocated per-stage histograms.
//! - [`attribution`]: which stage made a late or missed cycle late (one pure rule).
//! - [`machine`]: kernel facts judged once for `supervisor doctor` and the recorder.
//! - [`settings`]: the IPC settings of a `StackConfig`.

pub mod alloc_count;
pub mod attribution;
pub mod child;
pub mod child_report;
pub mod clock;
pub mod instance_lock;
pub mod machine;
pub mod rt;
pub mod signal;
pub mod timing;

/// The IPC settings (`delta_ipc::IpcSettings`) of a stack configuration.
pub mod settings {
    use delta_core::config::StackConfig;
    use delta_ipc::IpcSettings;

    /// `run.instance`, `run.clock`, `recorder.buffer_samples` and (test only)
    /// `fault_injection.torque_spare_publisher` and `torque_cmd_spare_publisher` of `cfg`.
    pub fn ipc_settings(cfg: &StackConfig) -> IpcSettings {
        IpcSettings {
            instance: cfg.run.instance.clone(),
            clock: cfg.run.clock,
            recorder_buffer_samples: cfg.recorder.buffer_samples as usize,
            torque_spare_publisher: cfg.fault_injection.torque_spare_publisher,
            torque_cmd_spare_publisher: cfg.fault_injection.torque_cmd_spare_publisher,
        }
    }
}

pub use settings::ipc_settings;

/// The log filter's directives for the third-party crates, after the level (`info,` or
/// `warn,` and these): what they would log that the stack reports itself.
///
/// - ethercrab logs every aborted SDO at ERROR, the probes of objects a drive may lack
///   (0x6072, 0x60E0) included: the EtherCAT driver and the tools report each failure
///   themselves, naming the drive and the object.
/// - ethercrab logs each reply that comes after its frame's deadline ("Failed to claim
///   receiving frame") at ERROR, formatting a line on the frame pump's thread, on the cycle's
///   path: the pump counts them (`late replies dropped` in the plant's exit line), and the
///   lost frame is the driver's to count (`ethercat::link`).
pub const THIRD_PARTY_LOG_DIRECTIVES: &str =
    "ethercrab::mailbox::coe=off,ethercrab::pdu_loop::frame_element=off";

/// The log filter: `$RUST_LOG` if set, else `level` with [`THIRD_PARTY_LOG_DIRECTIVES`].
pub fn log_filter(level: &str) -> tracing_subscriber::EnvFilter {
    tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| format!("{level},{THIRD_PARTY_LOG_DIRECTIVES}").into())
}
