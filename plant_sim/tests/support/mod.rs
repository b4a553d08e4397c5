//! Test-only helpers.
pub use plant_sim::virtual_drive;
