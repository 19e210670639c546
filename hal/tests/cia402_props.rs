//! Properties of the CiA 402 state machine over random controlword and request sequences.

use hal::PowerRequest;
use hal::cia402::{Device, Master, State, decode};
use ipc_types::DriveState;
use proptest::prelude::*;

fn request() -> impl Strategy<Value = PowerRequest> {
    prop_oneof![
        Just(PowerRequest::Enable),
        Just(PowerRequest::Disable),
        Just(PowerRequest::QuickStop),
        Just(PowerRequest::FaultReset),
    ]
}

/// Transitions the standard allows in one step (same state always allowed).
fn allowed(from: State, to: State) -> bool {
    use State as S;
    from == to
        || matches!(
            (from, to),
            (S::SwitchOnDisabled, S::ReadyToSwitchOn)
                | (S::ReadyToSwitchOn, S::SwitchedOn | S::SwitchOnDisabled)
                | (
                    S::SwitchedOn,
                    S::OperationEnabled | S::ReadyToSwitchOn | S::SwitchOnDisabled
                )
                | (
                    S::OperationEnabled,
                    S::SwitchedOn | S::ReadyToSwitchOn | S::SwitchOnDisabled | S::QuickStopActive
                )
                | (
                    S::QuickStopActive,
                    S::SwitchOnDisabled | S::OperationEnabled
                )
                | (S::Fault, S::SwitchOnDisabled)
                | (_, S::FaultReactionActive)
                | (S::FaultReactionActive, S::Fault)
        )
}

proptest! {
    /// Any controlword sequence, with faults and fault-reaction ends sprinkled in, only ever
    /// takes transitions of the standard, and the statusword always decodes to the state.
    #[test]
    fn device_takes_only_standard_transitions(
        steps in prop::collection::vec((any::<u16>(), 0u8..20), 1..200)
    ) {
        let mut d = Device::new();
        d.boot();
        for (cw, event) in steps {
            let before = d.state();
            match event {
                0 => d.raise_fault(0x1000),
                1 => d.finish_fault_reaction(),
                _ => d.apply(cw),
            }
            let after = d.state();
            prop_assert!(allowed(before, after), "{before:?} -> {after:?} on {cw:#06x}/{event}");
            prop_assert_eq!(State::from_statusword(d.statusword()), after);
        }
    }

    /// Whatever happened before, a master asking for `Enable` reaches Operation enabled within
    /// four cycles of a non-faulted drive, and `Disable` reaches a disabled drive in one.
    #[test]
    fn master_converges(history in prop::collection::vec(request(), 0..50), target in request()) {
        let mut m = Master::new();
        let mut d = Device::new();
        d.boot();
        for r in history {
            let cw = m.next_controlword(r, d.statusword());
            d.apply(cw);
        }
        let mut states = Vec::new();
        for _ in 0..4 {
            let cw = m.next_controlword(target, d.statusword());
            d.apply(cw);
            states.push(decode(d.statusword()));
        }
        match target {
            PowerRequest::Enable => prop_assert_eq!(states[3], DriveState::Enabled),
            PowerRequest::Disable => prop_assert!(states.iter().all(|s| *s == DriveState::Disabled)),
            PowerRequest::FaultReset => prop_assert_eq!(states[3], DriveState::Disabled),
            PowerRequest::QuickStop => prop_assert!(
                states[3] == DriveState::QuickStop || states[3] == DriveState::Disabled
            ),
        }
    }

    /// A latched fault is left only through a rising edge of bit 7.
    #[test]
    fn fault_needs_a_rising_edge(cws in prop::collection::vec(any::<u16>(), 1..100)) {
        let mut d = Device::new();
        d.boot();
        d.raise_fault(0x2000);
        d.finish_fault_reaction();
        let mut prev = 0u16;
        for cw in cws {
            d.apply(cw);
            let edge = cw & 0x80 != 0 && prev & 0x80 == 0;
            if d.state() != State::Fault {
                prop_assert!(edge, "left Fault on {cw:#06x} after {prev:#06x}");
                break;
            }
            prev = cw;
        }
    }
}
