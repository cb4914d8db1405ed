pub mod homing;
pub mod impedance;
pub mod omnisteering;
