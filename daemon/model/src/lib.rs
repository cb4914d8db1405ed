//! Robot model: floating-base rigid-body dynamics from URDF.
