//! Test-only helpers.
pub mod virtual_drive;
