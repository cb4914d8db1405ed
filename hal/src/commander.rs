//! Which daemon the HAL takes its commands from.
//!
//! The command service admits one publisher, but that is iceoryx2's first-come slot, not a
//! check the HAL makes. The HAL makes its own: a command whose `schema_version` is not this
//! build's is refused (its layout cannot be trusted), and so is a command from a second
//! commander while the first is still answering. A new commander is admitted only once the one
//! the HAL follows has gone silent and the HAL holds the robot itself (HAL hold or damp): the
//! ordinary daemon restart.

use chiron_ipc_types::{CommandHeader, HalMode, SCHEMA_VERSION};

/// The commander the HAL follows, and how many commands it refused.
#[derive(Debug, Default, Clone, Copy)]
pub struct CommanderGate {
    commander: u64,
    refused: u64,
}

impl CommanderGate {
    /// A gate that follows nobody yet: the first valid commander is admitted.
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether a command with this header may be applied, given the HAL's mode before this
    /// cycle's command handling. Refusals are counted; nothing allocates.
    pub fn admit(&mut self, header: &CommandHeader, mode: HalMode) -> bool {
        let admitted = header.schema_version == SCHEMA_VERSION
            && header.commander_id != 0
            && (self.commander == 0
                || header.commander_id == self.commander
                || matches!(mode, HalMode::Safe | HalMode::Damp));
        if admitted {
            self.commander = header.commander_id;
        } else {
            self.refused += 1;
        }
        admitted
    }

    /// The commander id followed now (0: none yet).
    pub fn commander(&self) -> u64 {
        self.commander
    }

    /// Commands refused since start: wrong schema, no commander id, or a second commander
    /// while the first still answers.
    pub fn refused(&self) -> u64 {
        self.refused
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::{JointCommand, Zeroed};

    fn header(commander_id: u64, schema_version: u32) -> CommandHeader {
        let mut c = JointCommand::zeroed();
        c.header.commander_id = commander_id;
        c.header.schema_version = schema_version;
        c.header
    }

    #[test]
    fn the_first_commander_is_followed_and_a_second_is_refused_while_it_answers() {
        let mut g = CommanderGate::new();
        assert!(g.admit(&header(7, SCHEMA_VERSION), HalMode::Safe));
        assert!(g.admit(&header(7, SCHEMA_VERSION), HalMode::Normal));
        assert!(!g.admit(&header(8, SCHEMA_VERSION), HalMode::Normal));
        assert!(!g.admit(&header(8, SCHEMA_VERSION), HalMode::Hold));
        assert_eq!(g.commander(), 7);
        assert_eq!(g.refused(), 2);
    }

    #[test]
    fn a_new_commander_takes_over_once_the_hal_holds_the_robot() {
        let mut g = CommanderGate::new();
        assert!(g.admit(&header(7, SCHEMA_VERSION), HalMode::Normal));
        assert!(g.admit(&header(9, SCHEMA_VERSION), HalMode::Safe));
        assert_eq!(g.commander(), 9);
        // the old one, come back from a stall, is now the foreign one
        assert!(!g.admit(&header(7, SCHEMA_VERSION), HalMode::Normal));
        let mut g = CommanderGate::new();
        assert!(g.admit(&header(7, SCHEMA_VERSION), HalMode::Normal));
        assert!(g.admit(&header(9, SCHEMA_VERSION), HalMode::Damp));
    }

    #[test]
    fn a_wrong_schema_or_a_missing_commander_id_is_refused() {
        let mut g = CommanderGate::new();
        assert!(!g.admit(&header(7, SCHEMA_VERSION + 1), HalMode::Safe));
        assert!(!g.admit(&header(0, SCHEMA_VERSION), HalMode::Safe));
        assert_eq!(g.commander(), 0);
        assert_eq!(g.refused(), 2);
    }
}
