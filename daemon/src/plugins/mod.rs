pub mod homing;
