//! chirond.
