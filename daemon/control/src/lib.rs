//! The active-suspension control law of the thesis.
