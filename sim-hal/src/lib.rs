//! MuJoCo-backed simulated robot (filled by its own issue).
