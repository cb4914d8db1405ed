//! Helpers shared by the system tests: locating binaries, unique service prefixes, process control.
