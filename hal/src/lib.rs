//! HAL runtime.
