pub mod homing;
pub mod impedance;
