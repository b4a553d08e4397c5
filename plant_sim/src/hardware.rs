//! The plant process's side of [`Hardware`] (the trait, its types and [`SimHardware`], the
//! simulated robot, are `delta_core::hardware`, below every driver): the one place the loops
//! enable, run and disable it.

pub use delta_core::hardware::{Hardware, Limits, Reading, SimHardware, Status};

/// Enables `hw` for the first sampling instant `t_ns`, runs `body` (the loop) on it, and
/// disables it on every exit path, a failed enable included (a drive may have been switched
/// on before the enable failed).
///
/// A failure is logged before the disable, not only by the process's last line: a drive's
/// shutdown takes up to seconds (`hardware.ethercat.shutdown_step_ms` per step, longer on a
/// bus that does not answer), and a supervisor that has given up on the start stops the
/// plant; the reason must be in the log before the shutdown begins.
pub fn run_enabled<H: Hardware, T>(
    hw: &mut H,
    t_ns: u64,
    body: impl FnOnce(&mut H) -> Result<T, crate::PlantSimError>,
) -> Result<T, crate::PlantSimError>
where
    crate::PlantSimError: From<H::Error>,
{
    let out = match hw.enable(t_ns) {
        Ok(()) => body(hw),
        Err(e) => Err(e.into()),
    };
    if let Err(e) = &out {
        tracing::error!("plant_sim: {e}; disabling the hardware");
    }
    hw.disable();
    out
}
