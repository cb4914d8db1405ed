//! The CiA 402 power drive state machine: statusword decoding, controlword commands, the
//! device side (what a drive does, used by the virtual drives) and the host side (which
//! controlword the HAL sends to walk a drive to "operation enabled", quick stop, and fault
//! reset on a rising edge of controlword bit 7).

/// Power states of CiA 402 (IEC 61800-7-201 figure "state machine").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Initialising; no command accepted.
    NotReadyToSwitchOn,
    /// Power stage off; waits for "shutdown".
    SwitchOnDisabled,
    /// Ready; waits for "switch on".
    ReadyToSwitchOn,
    /// Power stage on, no torque.
    SwitchedOn,
    /// Tracking the cyclic targets.
    OperationEnabled,
    /// Quick stop running (the drive brakes to standstill).
    QuickStopActive,
    /// Reacting to a fault (transient).
    FaultReactionActive,
    /// In fault; needs a fault reset (rising edge of controlword bit 7).
    Fault,
}

/// Statusword bit: fault.
pub const SW_FAULT: u16 = 1 << 3;
/// Statusword bit: voltage enabled.
pub const SW_VOLTAGE_ENABLED: u16 = 1 << 4;
/// Statusword bit: quick stop (active low: set when no quick stop runs).
pub const SW_QUICK_STOP: u16 = 1 << 5;
/// Statusword bit: warning.
pub const SW_WARNING: u16 = 1 << 7;
/// Statusword bit: remote (the drive obeys the fieldbus).
pub const SW_REMOTE: u16 = 1 << 9;

/// Controlword "shutdown" (→ ready to switch on).
pub const CW_SHUTDOWN: u16 = 0x0006;
/// Controlword "switch on" / "disable operation" (→ switched on).
pub const CW_SWITCH_ON: u16 = 0x0007;
/// Controlword "enable operation" (→ operation enabled).
pub const CW_ENABLE_OPERATION: u16 = 0x000F;
/// Controlword "disable voltage" (→ switch on disabled).
pub const CW_DISABLE_VOLTAGE: u16 = 0x0000;
/// Controlword "quick stop".
pub const CW_QUICK_STOP: u16 = 0x0002;
/// Controlword bit 7: fault reset, acted on at its rising edge.
pub const CW_FAULT_RESET: u16 = 0x0080;

impl State {
    /// Decodes the state from a statusword (bits 0–3, 5, 6); `None` for a bit pattern no
    /// state has.
    pub fn from_statusword(sw: u16) -> Option<State> {
        if sw & 0x4F == 0x00 {
            return Some(State::NotReadyToSwitchOn);
        }
        if sw & 0x4F == 0x40 {
            return Some(State::SwitchOnDisabled);
        }
        if sw & 0x4F == 0x0F {
            return Some(State::FaultReactionActive);
        }
        if sw & 0x4F == 0x08 {
            return Some(State::Fault);
        }
        match sw & 0x6F {
            0x21 => Some(State::ReadyToSwitchOn),
            0x23 => Some(State::SwitchedOn),
            0x27 => Some(State::OperationEnabled),
            0x07 => Some(State::QuickStopActive),
            _ => None,
        }
    }

    /// The statusword bits (0–6) a drive in this state reports.
    pub fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021 | SW_QUICK_STOP,
            State::SwitchedOn => 0x0023 | SW_QUICK_STOP | SW_VOLTAGE_ENABLED,
            State::OperationEnabled => 0x0027 | SW_QUICK_STOP | SW_VOLTAGE_ENABLED,
            State::QuickStopActive => 0x0007 | SW_VOLTAGE_ENABLED,
            State::FaultReactionActive => 0x000F,
            State::Fault => 0x0008,
        }
    }

    /// True when the power stage produces torque.
    pub fn torque_enabled(self) -> bool {
        matches!(self, State::OperationEnabled | State::QuickStopActive)
    }
}

/// A device-control command decoded from controlword bits 0–3 (bit 7 is handled apart).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// bit 1 = 0.
    DisableVoltage,
    /// bit 1 = 1, bit 2 = 0.
    QuickStop,
    /// x110.
    Shutdown,
    /// 0111.
    SwitchOn,
    /// 1111.
    EnableOperation,
}

impl Command {
    /// Decodes controlword bits 0–3.
    pub fn from_controlword(cw: u16) -> Command {
        if cw & 0x2 == 0 {
            Command::DisableVoltage
        } else if cw & 0x4 == 0 {
            Command::QuickStop
        } else if cw & 0x1 == 0 {
            Command::Shutdown
        } else if cw & 0x8 == 0 {
            Command::SwitchOn
        } else {
            Command::EnableOperation
        }
    }
}

/// The device side of the state machine, as a drive runs it.
#[derive(Debug, Clone)]
pub struct DeviceStateMachine {
    state: State,
    last_controlword: u16,
}

impl Default for DeviceStateMachine {
    fn default() -> Self {
        Self::new()
    }
}

impl DeviceStateMachine {
    /// A drive just after power-up, already through its self-test: switch on disabled.
    pub fn new() -> Self {
        DeviceStateMachine {
            state: State::SwitchOnDisabled,
            last_controlword: 0,
        }
    }

    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The statusword to report (state bits plus "remote").
    pub fn statusword(&self) -> u16 {
        self.state.statusword_bits() | SW_REMOTE
    }

    /// A fault occurred (over-current, lost SYNC, …): fault reaction, then fault.
    pub fn fault(&mut self) {
        self.state = State::FaultReactionActive;
    }

    /// Ends a fault reaction (the drive has stopped its power stage) → fault.
    pub fn finish_fault_reaction(&mut self) {
        if self.state == State::FaultReactionActive {
            self.state = State::Fault;
        }
    }

    /// A local quick stop (e.g. the abort-connection reaction 0x6007 = 3): operation enabled
    /// → quick stop active; a drive without torque goes to switch on disabled (transitions
    /// 11, 7, 10).
    pub fn quick_stop(&mut self) {
        self.state = match self.state {
            State::OperationEnabled => State::QuickStopActive,
            State::ReadyToSwitchOn | State::SwitchedOn => State::SwitchOnDisabled,
            s => s,
        };
    }

    /// A local "disable voltage" (0x6007 = 2): power stage off, switch on disabled.
    pub fn disable_voltage(&mut self) {
        self.state = match self.state {
            State::ReadyToSwitchOn
            | State::SwitchedOn
            | State::OperationEnabled
            | State::QuickStopActive => State::SwitchOnDisabled,
            s => s,
        };
    }

    /// A running quick stop reached standstill → switch on disabled.
    pub fn finish_quick_stop(&mut self) {
        if self.state == State::QuickStopActive {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// Applies a received controlword. `fault_cleared` tells whether the fault condition
    /// is gone (a fault reset is refused while it persists). Returns true on a fault reset.
    pub fn apply_controlword(&mut self, cw: u16, fault_cleared: bool) -> bool {
        let rising_reset = cw & CW_FAULT_RESET != 0 && self.last_controlword & CW_FAULT_RESET == 0;
        self.last_controlword = cw;
        use Command as C;
        use State as S;
        if self.state == S::Fault {
            if rising_reset && fault_cleared {
                self.state = S::SwitchOnDisabled; // transition 15
                return true;
            }
            return false;
        }
        let cmd = C::from_controlword(cw);
        self.state = match (self.state, cmd) {
            (S::NotReadyToSwitchOn | S::FaultReactionActive | S::Fault, _) => self.state,
            (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn, // 2
            (S::SwitchOnDisabled, _) => S::SwitchOnDisabled,
            (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn, // 3
            (S::ReadyToSwitchOn, C::EnableOperation) => S::OperationEnabled, // 3 + 4
            (S::ReadyToSwitchOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled, // 7
            (S::ReadyToSwitchOn, C::Shutdown) => S::ReadyToSwitchOn,
            (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled, // 4
            (S::SwitchedOn, C::Shutdown) => S::ReadyToSwitchOn,         // 6
            (S::SwitchedOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled, // 10
            (S::SwitchedOn, C::SwitchOn) => S::SwitchedOn,
            (S::OperationEnabled, C::SwitchOn) => S::SwitchedOn, // 5
            (S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn, // 8
            (S::OperationEnabled, C::DisableVoltage) => S::SwitchOnDisabled, // 9
            (S::OperationEnabled, C::QuickStop) => S::QuickStopActive, // 11
            (S::OperationEnabled, C::EnableOperation) => S::OperationEnabled,
            (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled, // 12
            (S::QuickStopActive, C::EnableOperation) => S::OperationEnabled, // 16
            (S::QuickStopActive, _) => S::QuickStopActive,
        };
        false
    }
}

/// What the HAL wants from a drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// Operation enabled (tracking targets).
    Enabled,
    /// Power stage off (switch on disabled).
    Disabled,
    /// Quick stop (brake to standstill).
    QuickStop,
}

/// The host side: chooses each cycle's controlword from the drive's reported state.
///
/// A fault reset is sent as a rising edge of bit 7: if the previous controlword had the bit
/// set, one cycle with it clear comes first.
#[derive(Debug, Clone, Default)]
pub struct HostStateMachine {
    last_controlword: u16,
    reset_requested: bool,
    /// A controlword has been sent by this host: before that, the drive's last controlword is
    /// unknown (a previous HAL session may have left bit 7 set), so a reset sends bit 7 low
    /// first (found by fuzzing: a fresh host's reset met a drive whose bit 7 was still high,
    /// saw no rising edge, and the drive stayed in fault).
    sent_any: bool,
}

impl HostStateMachine {
    /// A fresh host side.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks for one fault reset, sent the next time the drive is seen in fault.
    pub fn request_fault_reset(&mut self) {
        self.reset_requested = true;
    }

    /// True while a requested fault reset has not been sent yet.
    pub fn fault_reset_pending(&self) -> bool {
        self.reset_requested
    }

    /// The controlword to send now, given the drive's last reported state (`None`: unknown).
    pub fn controlword(&mut self, state: Option<State>, target: Target) -> u16 {
        use State as S;
        let cw = match (state, target) {
            (Some(S::Fault), _) => {
                if self.reset_requested {
                    if self.last_controlword & CW_FAULT_RESET != 0 || !self.sent_any {
                        CW_DISABLE_VOLTAGE // bring bit 7 low first: a reset needs a rising edge
                    } else {
                        self.reset_requested = false;
                        CW_FAULT_RESET
                    }
                } else {
                    CW_DISABLE_VOLTAGE
                }
            }
            (None | Some(S::NotReadyToSwitchOn | S::FaultReactionActive), _) => CW_DISABLE_VOLTAGE,
            (_, Target::Disabled) => CW_DISABLE_VOLTAGE,
            (Some(S::OperationEnabled), Target::QuickStop) => CW_QUICK_STOP,
            (Some(S::QuickStopActive), Target::QuickStop) => CW_QUICK_STOP,
            (Some(_), Target::QuickStop) => CW_DISABLE_VOLTAGE,
            (Some(S::SwitchOnDisabled), Target::Enabled) => CW_SHUTDOWN,
            (Some(S::ReadyToSwitchOn), Target::Enabled) => CW_SWITCH_ON,
            (Some(S::SwitchedOn | S::OperationEnabled), Target::Enabled) => CW_ENABLE_OPERATION,
            (Some(S::QuickStopActive), Target::Enabled) => CW_DISABLE_VOLTAGE,
        };
        self.last_controlword = cw;
        self.sent_any = true;
        cw
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    #[test]
    fn statusword_round_trips_every_state() {
        for s in ALL {
            assert_eq!(
                State::from_statusword(s.statusword_bits() | SW_REMOTE | SW_WARNING),
                Some(s)
            );
        }
        assert_eq!(State::from_statusword(0x0021 & !0x20), None);
    }

    #[test]
    fn host_walks_a_drive_to_operation_enabled() {
        let mut dev = DeviceStateMachine::new();
        let mut host = HostStateMachine::new();
        let mut seen = vec![dev.state()];
        for _ in 0..5 {
            let cw = host.controlword(Some(dev.state()), Target::Enabled);
            dev.apply_controlword(cw, true);
            if seen.last() != Some(&dev.state()) {
                seen.push(dev.state());
            }
        }
        assert_eq!(
            seen,
            [
                State::SwitchOnDisabled,
                State::ReadyToSwitchOn,
                State::SwitchedOn,
                State::OperationEnabled
            ]
        );
    }

    #[test]
    fn fault_reset_needs_a_rising_edge_and_a_cleared_fault() {
        let mut dev = DeviceStateMachine::new();
        dev.fault();
        dev.finish_fault_reaction();
        assert_eq!(dev.state(), State::Fault);
        // bit 7 held high is not a rising edge after the first frame
        assert!(!dev.apply_controlword(CW_FAULT_RESET, false)); // fault persists → refused
        assert!(!dev.apply_controlword(CW_FAULT_RESET, true)); // still high: no edge
        assert_eq!(dev.state(), State::Fault);
        dev.apply_controlword(0, true);
        assert!(dev.apply_controlword(CW_FAULT_RESET, true));
        assert_eq!(dev.state(), State::SwitchOnDisabled);

        // a requested reset goes out as bit 7 low, then high
        let low_then_high = |host: &mut HostStateMachine| {
            host.request_fault_reset();
            assert_eq!(
                host.controlword(Some(State::Fault), Target::Enabled),
                CW_DISABLE_VOLTAGE
            );
            assert!(host.fault_reset_pending());
            assert_eq!(
                host.controlword(Some(State::Fault), Target::Enabled),
                CW_FAULT_RESET
            );
        };
        // a fresh host does not know the drive's last word: low first, then the reset
        let mut host = HostStateMachine::new();
        low_then_high(&mut host);
        // the host produces low-then-high when its last word had bit 7 set
        low_then_high(&mut host);
        assert!(!host.fault_reset_pending());
        // without a request, a faulted drive only gets "disable voltage"
        assert_eq!(
            host.controlword(Some(State::Fault), Target::Enabled),
            CW_DISABLE_VOLTAGE
        );
    }

    #[test]
    fn quick_stop_and_disable() {
        let mut dev = DeviceStateMachine::new();
        for cw in [CW_SHUTDOWN, CW_ENABLE_OPERATION] {
            dev.apply_controlword(cw, true);
        }
        assert_eq!(dev.state(), State::OperationEnabled);
        let mut host = HostStateMachine::new();
        let cw = host.controlword(Some(dev.state()), Target::QuickStop);
        dev.apply_controlword(cw, true);
        assert_eq!(dev.state(), State::QuickStopActive);
        assert!(dev.state().torque_enabled());
        dev.finish_quick_stop();
        assert_eq!(dev.state(), State::SwitchOnDisabled);
        dev.apply_controlword(CW_SHUTDOWN, true);
        assert_eq!(dev.state(), State::ReadyToSwitchOn);
        dev.apply_controlword(host.controlword(Some(dev.state()), Target::Disabled), true);
        assert_eq!(dev.state(), State::SwitchOnDisabled);
    }
}
