//! Sans-I/O CiA 402 (IEC 61800-7-201) power state machine, both sides.
//!
//! - [`Master`]: the controller's side. Each cycle it turns the wanted [`PowerRequest`] and
//!   the drive's last statusword into the next controlword, one state-machine step at a time
//!   (0x0006 shutdown -> 0x0007 switch on -> 0x000F enable operation), and [`decode`] maps a
//!   statusword onto [`DriveState`].
//! - [`Device`]: the drive's side, used by the simulated drive and the EtherCAT slave
//!   emulator: it applies controlwords and reports statuswords.
//!
//! Both are plain `Copy` state with no I/O, allocation or panics, so they run in the hard
//! loop and replay bit-identically in tests.
//!
//! # Example
//! ```
//! use hal::PowerRequest;
//! use hal::cia402::{Device, Master, State, decode};
//! use ipc_types::DriveState;
//!
//! let mut master = Master::new();
//! let mut drive = Device::new();
//! drive.boot();
//! for _ in 0..3 {
//!     let cw = master.next_controlword(PowerRequest::Enable, drive.statusword());
//!     drive.apply(cw);
//! }
//! assert_eq!(drive.state(), State::OperationEnabled);
//! assert_eq!(decode(drive.statusword()), DriveState::Enabled);
//! ```

use crate::PowerRequest;
use ipc_types::DriveState;

/// Controlword commands (object 0x6040).
pub mod cw {
    /// Shutdown: to Ready to switch on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: to Switched on (also "disable operation" from Operation enabled).
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage: to Switch on disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop (bit 2 cleared while bit 1 set).
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset: effective on the rising edge of this bit.
    pub const FAULT_RESET_BIT: u16 = 0x0080;
}

/// Statusword bits (object 0x6041).
pub mod sw {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Active low: 0 while a quick stop is in progress.
    pub const QUICK_STOP: u16 = 1 << 5;
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
}

/// The states of the CiA 402 power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl State {
    /// Decodes the state bits of a statusword (masks 0x4F / 0x6F of the standard).
    pub fn from_statusword(statusword: u16) -> Self {
        match statusword & 0x4F {
            0x00 => return Self::NotReadyToSwitchOn,
            0x40 => return Self::SwitchOnDisabled,
            0x0F => return Self::FaultReactionActive,
            0x08 => return Self::Fault,
            _ => {}
        }
        match statusword & 0x6F {
            0x21 => Self::ReadyToSwitchOn,
            0x23 => Self::SwitchedOn,
            0x27 => Self::OperationEnabled,
            0x07 => Self::QuickStopActive,
            // Bit patterns the standard leaves undefined: treat as not ready, which the
            // master answers with "disable voltage", the safe direction.
            _ => Self::NotReadyToSwitchOn,
        }
    }

    /// The statusword state bits of this state (bits 0-3, 5, 6), without bit 4 (voltage).
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x00,
            Self::SwitchOnDisabled => 0x40,
            Self::ReadyToSwitchOn => 0x21,
            Self::SwitchedOn => 0x23,
            Self::OperationEnabled => 0x27,
            Self::QuickStopActive => 0x07,
            Self::FaultReactionActive => 0x0F,
            Self::Fault => 0x08,
        }
    }

    /// True where the power stage is energised (the drive may hold or move the joint).
    pub fn is_powered(self) -> bool {
        matches!(
            self,
            Self::ReadyToSwitchOn
                | Self::SwitchedOn
                | Self::OperationEnabled
                | Self::QuickStopActive
                | Self::FaultReactionActive
        )
    }
}

/// The controller's view of a statusword: `Fault` when `(sw & 0x4F) == 0x08` or a fault
/// reaction is running, `Enabled` only in Operation enabled, `QuickStop` while a quick stop is
/// active, `Disabled` otherwise.
pub fn decode(statusword: u16) -> DriveState {
    match State::from_statusword(statusword) {
        State::OperationEnabled => DriveState::Enabled,
        State::Fault | State::FaultReactionActive => DriveState::Fault,
        State::QuickStopActive => DriveState::QuickStop,
        _ => DriveState::Disabled,
    }
}

/// Master side of one drive: remembers the last controlword it produced, which the fault
/// reset needs (it acts on the rising edge of bit 7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Master {
    last_controlword: u16,
}

impl Master {
    /// A master whose last controlword was 0 (disable voltage).
    pub const fn new() -> Self {
        Self {
            last_controlword: 0,
        }
    }

    /// The controlword sent last.
    pub fn last_controlword(&self) -> u16 {
        self.last_controlword
    }

    /// The next controlword toward `request`, given the drive's last statusword.
    ///
    /// - `Enable` walks Switch on disabled -> Ready -> Switched on -> Operation enabled, one
    ///   step per call; from Quick stop active it first disables voltage (a quick stop is
    ///   left only through a deliberate re-enable sequence). It never resets a fault.
    /// - `Disable` disables voltage in every state.
    /// - `QuickStop` sends quick stop; the drive ramps down and holds.
    /// - `FaultReset` in Fault alternates bit 7 high and low so that every second cycle is a
    ///   rising edge (a drive whose fault cause persists gets repeated attempts); outside
    ///   Fault it disables voltage, so the drive lands in Switch on disabled either way.
    pub fn next_controlword(&mut self, request: PowerRequest, statusword: u16) -> u16 {
        let state = State::from_statusword(statusword);
        let next = match request {
            PowerRequest::Enable => match state {
                State::SwitchOnDisabled => cw::SHUTDOWN,
                State::ReadyToSwitchOn => cw::SWITCH_ON,
                State::SwitchedOn | State::OperationEnabled => cw::ENABLE_OPERATION,
                State::QuickStopActive
                | State::NotReadyToSwitchOn
                | State::FaultReactionActive
                | State::Fault => cw::DISABLE_VOLTAGE,
            },
            PowerRequest::Disable => cw::DISABLE_VOLTAGE,
            PowerRequest::QuickStop => cw::QUICK_STOP,
            PowerRequest::FaultReset => match state {
                State::Fault if self.last_controlword & cw::FAULT_RESET_BIT == 0 => {
                    cw::FAULT_RESET_BIT
                }
                _ => cw::DISABLE_VOLTAGE,
            },
        };
        self.last_controlword = next;
        next
    }
}

/// Decoded controlword commands (table of the standard, bits 0-3 and 7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    Shutdown,
    SwitchOn,
    EnableOperation,
    DisableVoltage,
    QuickStop,
    /// Bit 7 set: fault reset (acts on its rising edge).
    FaultReset,
}

impl Command {
    /// Decodes a controlword. Bit 7 dominates; then the masks of the standard.
    pub fn from_controlword(controlword: u16) -> Self {
        if controlword & cw::FAULT_RESET_BIT != 0 {
            return Self::FaultReset;
        }
        if controlword & 0x02 == 0 {
            Self::DisableVoltage
        } else if controlword & 0x04 == 0 {
            Self::QuickStop
        } else if controlword & 0x0F == 0x0F {
            Self::EnableOperation
        } else if controlword & 0x07 == 0x07 {
            Self::SwitchOn
        } else {
            Self::Shutdown
        }
    }
}

/// Device side of one drive.
///
/// The owner calls [`Device::boot`] once (Not ready to switch on -> Switch on disabled, the
/// automatic transition 1), [`Device::apply`] with every received controlword, and
/// [`Device::raise_fault`] when its own supervision trips (limit, watchdog), then
/// [`Device::finish_fault_reaction`] once the fault reaction (braking) is done: the drive, not
/// the master, decides when Fault reaction active ends, so a drive whose master went silent
/// still reaches Fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Device {
    state: State,
    last_controlword: u16,
    error_code: u16,
}

impl Default for Device {
    fn default() -> Self {
        Self::new()
    }
}

impl Device {
    /// A device in Not ready to switch on.
    pub const fn new() -> Self {
        Self {
            state: State::NotReadyToSwitchOn,
            last_controlword: 0,
            error_code: 0,
        }
    }

    /// Completes initialisation: Not ready to switch on -> Switch on disabled.
    pub fn boot(&mut self) {
        if self.state == State::NotReadyToSwitchOn {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// Current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Error code (0x603F) of the latched fault; 0 when none.
    pub fn error_code(&self) -> u16 {
        self.error_code
    }

    /// Statusword: state bits, voltage enabled (bit 4) where powered, remote (bit 9).
    pub fn statusword(&self) -> u16 {
        let mut s = self.state.statusword_bits() | sw::REMOTE;
        if self.state.is_powered() {
            s |= sw::VOLTAGE_ENABLED;
        }
        s
    }

    /// Starts a fault reaction with `error_code` (0x603F), from any state. A fault already
    /// latched keeps its first error code.
    pub fn raise_fault(&mut self, error_code: u16) {
        match self.state {
            State::Fault | State::FaultReactionActive => {}
            _ => {
                self.state = State::FaultReactionActive;
                self.error_code = error_code;
            }
        }
    }

    /// Ends a running fault reaction: Fault reaction active -> Fault. No effect otherwise.
    pub fn finish_fault_reaction(&mut self) {
        if self.state == State::FaultReactionActive {
            self.state = State::Fault;
        }
    }

    /// Applies one received controlword: at most one transition of the state machine.
    pub fn apply(&mut self, controlword: u16) {
        let rising_reset = controlword & cw::FAULT_RESET_BIT != 0
            && self.last_controlword & cw::FAULT_RESET_BIT == 0;
        self.last_controlword = controlword;
        let cmd = Command::from_controlword(controlword);
        use Command as C;
        use State as S;
        self.state = match (self.state, cmd) {
            (S::NotReadyToSwitchOn, _) => S::NotReadyToSwitchOn,
            (S::FaultReactionActive, _) => S::FaultReactionActive,
            (S::Fault, C::FaultReset) if rising_reset => {
                self.error_code = 0;
                S::SwitchOnDisabled
            }
            (S::Fault, _) => S::Fault,
            // Bit 7 outside Fault: no transition (the standard makes it a no-op there).
            (s, C::FaultReset) => s,
            (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn,
            (S::SwitchOnDisabled, _) => S::SwitchOnDisabled,
            (S::ReadyToSwitchOn, C::SwitchOn | C::EnableOperation) => {
                // 0x000F from Ready goes through Switched on (transition 3), one step per cycle.
                S::SwitchedOn
            }
            (S::ReadyToSwitchOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled,
            (S::ReadyToSwitchOn, C::Shutdown) => S::ReadyToSwitchOn,
            (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled,
            (S::SwitchedOn, C::Shutdown) => S::ReadyToSwitchOn,
            (S::SwitchedOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled,
            (S::SwitchedOn, C::SwitchOn) => S::SwitchedOn,
            (S::OperationEnabled, C::EnableOperation) => S::OperationEnabled,
            (S::OperationEnabled, C::SwitchOn) => S::SwitchedOn,
            (S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn,
            (S::OperationEnabled, C::DisableVoltage) => S::SwitchOnDisabled,
            (S::OperationEnabled, C::QuickStop) => S::QuickStopActive,
            // Quick stop option code 6: ramp down and stay; leave by disable voltage, or
            // re-enable (transition 16).
            (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled,
            (S::QuickStopActive, C::EnableOperation) => S::OperationEnabled,
            (S::QuickStopActive, _) => S::QuickStopActive,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn booted() -> Device {
        let mut d = Device::new();
        d.boot();
        d
    }

    fn device_in(state: State) -> Device {
        let mut d = booted();
        let path: &[u16] = match state {
            State::NotReadyToSwitchOn => return Device::new(),
            State::SwitchOnDisabled => &[],
            State::ReadyToSwitchOn => &[0x06],
            State::SwitchedOn => &[0x06, 0x07],
            State::OperationEnabled => &[0x06, 0x07, 0x0F],
            State::QuickStopActive => &[0x06, 0x07, 0x0F, 0x02],
            State::FaultReactionActive => {
                d.raise_fault(0x1234);
                return d;
            }
            State::Fault => {
                d.raise_fault(0x1234);
                d.finish_fault_reaction();
                return d;
            }
        };
        for &c in path {
            d.apply(c);
        }
        assert_eq!(d.state(), state);
        d
    }

    #[test]
    fn statusword_round_trips_every_state() {
        for s in [
            State::NotReadyToSwitchOn,
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::OperationEnabled,
            State::QuickStopActive,
            State::FaultReactionActive,
            State::Fault,
        ] {
            let d = device_in(s);
            assert_eq!(State::from_statusword(d.statusword()), s);
            // Extra bits (warning, target reached, manufacturer bits) do not change the state.
            assert_eq!(State::from_statusword(d.statusword() | 0xFC80), s);
        }
    }

    #[test]
    fn enable_sequence_statuswords() {
        let mut d = booted();
        assert_eq!(d.statusword() & 0x6F, 0x40 & 0x6F);
        d.apply(0x06);
        assert_eq!(d.statusword() & 0x6F, 0x21);
        d.apply(0x07);
        assert_eq!(d.statusword() & 0x6F, 0x23);
        d.apply(0x0F);
        assert_eq!(d.statusword() & 0x6F, 0x27);
    }

    #[test]
    fn fault_decodes_by_mask() {
        assert_eq!(decode(0x0008), DriveState::Fault);
        assert_eq!(decode(0x0218), DriveState::Fault);
        assert_eq!(decode(0x000F), DriveState::Fault);
        assert_eq!(decode(0x0237), DriveState::Enabled);
        assert_eq!(decode(0x0217), DriveState::QuickStop);
        assert_eq!(decode(0x0250), DriveState::Disabled);
        assert_eq!(decode(0x0231), DriveState::Disabled);
        assert_eq!(decode(0x0233), DriveState::Disabled);
        assert_eq!(decode(0x0000), DriveState::Disabled);
    }

    #[test]
    fn device_transitions_table() {
        use State as S;
        // (from, controlword, to)
        let table: &[(S, u16, S)] = &[
            (S::NotReadyToSwitchOn, 0x06, S::NotReadyToSwitchOn),
            (S::SwitchOnDisabled, 0x06, S::ReadyToSwitchOn),
            (S::SwitchOnDisabled, 0x0F, S::SwitchOnDisabled),
            (S::SwitchOnDisabled, 0x00, S::SwitchOnDisabled),
            (S::ReadyToSwitchOn, 0x07, S::SwitchedOn),
            (S::ReadyToSwitchOn, 0x0F, S::SwitchedOn),
            (S::ReadyToSwitchOn, 0x00, S::SwitchOnDisabled),
            (S::ReadyToSwitchOn, 0x02, S::SwitchOnDisabled),
            (S::ReadyToSwitchOn, 0x06, S::ReadyToSwitchOn),
            (S::SwitchedOn, 0x0F, S::OperationEnabled),
            (S::SwitchedOn, 0x06, S::ReadyToSwitchOn),
            (S::SwitchedOn, 0x00, S::SwitchOnDisabled),
            (S::SwitchedOn, 0x02, S::SwitchOnDisabled),
            (S::SwitchedOn, 0x07, S::SwitchedOn),
            (S::OperationEnabled, 0x0F, S::OperationEnabled),
            (S::OperationEnabled, 0x07, S::SwitchedOn),
            (S::OperationEnabled, 0x06, S::ReadyToSwitchOn),
            (S::OperationEnabled, 0x00, S::SwitchOnDisabled),
            (S::OperationEnabled, 0x02, S::QuickStopActive),
            (S::OperationEnabled, 0x0B, S::QuickStopActive),
            (S::QuickStopActive, 0x02, S::QuickStopActive),
            (S::QuickStopActive, 0x00, S::SwitchOnDisabled),
            (S::QuickStopActive, 0x0F, S::OperationEnabled),
            (S::FaultReactionActive, 0x0F, S::FaultReactionActive),
            (S::FaultReactionActive, 0x80, S::FaultReactionActive),
            (S::Fault, 0x0F, S::Fault),
            (S::Fault, 0x80, S::SwitchOnDisabled),
        ];
        for &(from, c, to) in table {
            let mut d = device_in(from);
            d.apply(c);
            assert_eq!(d.state(), to, "{from:?} --{c:#06x}--> expected {to:?}");
        }
    }

    #[test]
    fn fault_reset_needs_a_rising_edge() {
        let mut d = device_in(State::OperationEnabled);
        // Bit 7 already high when the fault arrives: no edge, no reset.
        d.apply(0x80);
        d.raise_fault(0x8612);
        assert_eq!(d.error_code(), 0x8612);
        d.finish_fault_reaction();
        d.apply(0x80);
        assert_eq!(d.state(), State::Fault);
        d.apply(0x80);
        assert_eq!(d.state(), State::Fault);
        d.apply(0x00);
        d.apply(0x80);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        assert_eq!(d.error_code(), 0);
    }

    #[test]
    fn first_fault_code_is_kept() {
        let mut d = device_in(State::OperationEnabled);
        d.raise_fault(1);
        d.raise_fault(2);
        assert_eq!(d.error_code(), 1);
        assert_eq!(d.state(), State::FaultReactionActive);
        assert!(d.statusword() & sw::VOLTAGE_ENABLED != 0);
    }

    #[test]
    fn master_enable_walks_one_step_per_cycle() {
        let mut m = Master::new();
        let mut d = booted();
        let mut seen = [0u16; 4];
        for s in seen.iter_mut() {
            *s = m.next_controlword(PowerRequest::Enable, d.statusword());
            d.apply(*s);
        }
        assert_eq!(seen, [0x06, 0x07, 0x0F, 0x0F]);
        assert_eq!(d.state(), State::OperationEnabled);
    }

    #[test]
    fn master_enable_from_every_state() {
        use State as S;
        let expect: &[(S, u16)] = &[
            (S::NotReadyToSwitchOn, 0x00),
            (S::SwitchOnDisabled, 0x06),
            (S::ReadyToSwitchOn, 0x07),
            (S::SwitchedOn, 0x0F),
            (S::OperationEnabled, 0x0F),
            (S::QuickStopActive, 0x00),
            (S::FaultReactionActive, 0x00),
            (S::Fault, 0x00),
        ];
        for &(s, c) in expect {
            let mut m = Master::new();
            let d = device_in(s);
            assert_eq!(
                m.next_controlword(PowerRequest::Enable, d.statusword()),
                c,
                "{s:?}"
            );
        }
    }

    #[test]
    fn master_disable_and_quick_stop() {
        let mut m = Master::new();
        let mut d = device_in(State::OperationEnabled);
        let c = m.next_controlword(PowerRequest::QuickStop, d.statusword());
        assert_eq!(c, 0x02);
        d.apply(c);
        assert_eq!(d.state(), State::QuickStopActive);
        assert_eq!(decode(d.statusword()), DriveState::QuickStop);
        // Holding the quick stop keeps it.
        d.apply(m.next_controlword(PowerRequest::QuickStop, d.statusword()));
        assert_eq!(d.state(), State::QuickStopActive);
        // Enable from quick stop goes through Switch on disabled.
        d.apply(m.next_controlword(PowerRequest::Enable, d.statusword()));
        assert_eq!(d.state(), State::SwitchOnDisabled);
        for _ in 0..3 {
            d.apply(m.next_controlword(PowerRequest::Enable, d.statusword()));
        }
        assert_eq!(d.state(), State::OperationEnabled);
        let c = m.next_controlword(PowerRequest::Disable, d.statusword());
        assert_eq!(c, 0x00);
        d.apply(c);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        assert_eq!(decode(d.statusword()), DriveState::Disabled);
    }

    #[test]
    fn master_fault_reset_then_enable() {
        let mut m = Master::new();
        let mut d = device_in(State::OperationEnabled);
        d.raise_fault(0x8130);
        d.finish_fault_reaction();
        // Enable never resets a fault.
        for _ in 0..5 {
            d.apply(m.next_controlword(PowerRequest::Enable, d.statusword()));
        }
        assert_eq!(d.state(), State::Fault);
        let c1 = m.next_controlword(PowerRequest::FaultReset, d.statusword());
        assert_eq!(c1, 0x80);
        d.apply(c1);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        assert_eq!(
            m.next_controlword(PowerRequest::FaultReset, d.statusword()),
            0x00
        );
        for _ in 0..3 {
            d.apply(m.next_controlword(PowerRequest::Enable, d.statusword()));
        }
        assert_eq!(d.state(), State::OperationEnabled);
    }

    #[test]
    fn master_fault_reset_alternates_while_fault_persists() {
        let mut m = Master::new();
        let fault_sw = device_in(State::Fault).statusword();
        let seq: [u16; 4] =
            core::array::from_fn(|_| m.next_controlword(PowerRequest::FaultReset, fault_sw));
        assert_eq!(seq, [0x80, 0x00, 0x80, 0x00]);
    }

    #[test]
    fn command_decoding() {
        assert_eq!(Command::from_controlword(0x06), Command::Shutdown);
        assert_eq!(Command::from_controlword(0x07), Command::SwitchOn);
        assert_eq!(Command::from_controlword(0x0F), Command::EnableOperation);
        assert_eq!(Command::from_controlword(0x00), Command::DisableVoltage);
        assert_eq!(Command::from_controlword(0x0D), Command::DisableVoltage);
        assert_eq!(Command::from_controlword(0x02), Command::QuickStop);
        assert_eq!(Command::from_controlword(0x8F), Command::FaultReset);
    }
}
