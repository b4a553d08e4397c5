//! The CiA 402 (IEC 61800-7-201) drive state machine, as the master drives it: pure (no I/O, no
//! clock, no allocation), one call per cycle.
//!
//! [`State::from_statusword`] decodes the statusword (0x6041) by the table of CiA 402
//! (section 6.3.2, bits 0-3, 5 and 6; `x` = don't care):
//!
//! | state | statusword | mask |
//! |---|---|---|
//! | Not ready to switch on | `x0xx 0000` | 0x4F = 0x00 |
//! | Switch on disabled | `x1xx 0000` | 0x4F = 0x40 |
//! | Ready to switch on | `x01x 0001` | 0x6F = 0x21 |
//! | Switched on | `x01x 0011` | 0x6F = 0x23 |
//! | Operation enabled | `x01x 0111` | 0x6F = 0x27 |
//! | Quick stop active | `x00x 0111` | 0x6F = 0x07 |
//! | Fault reaction active | `x0xx 1111` | 0x4F = 0x0F |
//! | Fault | `x0xx 1000` | 0x4F = 0x08 |
//!
//! [`Controlword`] holds the device control commands (0x6040, bits 0-3 and 7): shutdown
//! 0x06, switch on 0x07, enable operation 0x0F, disable voltage 0x00, quick stop 0x02,
//! disable operation 0x07, fault reset 0x80 (its rising edge).
//!
//! [`Drive::step`] answers the state the drive reports with the command that moves it one
//! transition towards the [`Target`]: shutdown -> switch on -> enable operation to enable; a
//! quick stop, then disable voltage, to stop ([`Shutdown`]). A fault is reset only when asked
//! ([`Drive::request_fault_reset`]), never by itself: a drive in Fault stays there.

/// A state of the CiA 402 power drive state machine, decoded from the statusword.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Low-level power and initialisation; no command is accepted.
    NotReadyToSwitchOn,
    /// Initialised; high voltage may be applied, the drive is not powered.
    SwitchOnDisabled,
    /// Waiting for switch on.
    ReadyToSwitchOn,
    /// Power stage on, no torque.
    SwitchedOn,
    /// The drive follows its set-points (here the target torque).
    OperationEnabled,
    /// Quick stop function being executed (or done, per the quick stop option code).
    QuickStopActive,
    /// A fault occurred; the fault reaction is being executed.
    FaultReactionActive,
    /// Fault; power disabled.
    Fault,
}

/// Statusword bits used beyond the state.
pub mod sw {
    /// Bit 3: fault.
    pub const FAULT: u16 = 1 << 3;
    /// Bit 4: voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Bit 5: quick stop (active low).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Bit 7: warning.
    pub const WARNING: u16 = 1 << 7;
    /// Bit 9: remote (the controlword is obeyed).
    pub const REMOTE: u16 = 1 << 9;
}

impl State {
    /// Decodes the state bits of a statusword (CiA 402 table, module docs).
    pub fn from_statusword(sw: u16) -> Self {
        match sw & 0x4F {
            0x00 => return Self::NotReadyToSwitchOn,
            0x40 => return Self::SwitchOnDisabled,
            0x0F => return Self::FaultReactionActive,
            0x08 => return Self::Fault,
            _ => {}
        }
        match sw & 0x6F {
            0x21 => Self::ReadyToSwitchOn,
            0x23 => Self::SwitchedOn,
            0x27 => Self::OperationEnabled,
            0x07 => Self::QuickStopActive,
            // Bit patterns the table leaves undefined: treat as not ready (no power).
            _ => Self::NotReadyToSwitchOn,
        }
    }

    /// The statusword a drive in this state reports (bits 0-3, 5, 6; bit 4 set while powered).
    /// The inverse of [`State::from_statusword`], for drive emulators and tests.
    pub fn statusword(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x0000,
            Self::SwitchOnDisabled => 0x0040,
            Self::ReadyToSwitchOn => 0x0021,
            Self::SwitchedOn => 0x0023 | sw::VOLTAGE_ENABLED,
            Self::OperationEnabled => 0x0027 | sw::VOLTAGE_ENABLED,
            Self::QuickStopActive => 0x0007 | sw::VOLTAGE_ENABLED,
            Self::FaultReactionActive => 0x000F,
            Self::Fault => 0x0008,
        }
    }

    /// The fault bit is set (Fault or Fault reaction active).
    pub fn is_fault(self) -> bool {
        matches!(self, Self::Fault | Self::FaultReactionActive)
    }
}

/// A controlword (0x6040) command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Controlword {
    /// 0x0006: to Ready to switch on (transitions 2, 6, 8).
    Shutdown,
    /// 0x0007: to Switched on (transition 3); from Operation enabled this is "disable
    /// operation" (transition 5).
    SwitchOn,
    /// 0x000F: to Operation enabled (transitions 4, 16).
    EnableOperation,
    /// 0x0000: to Switch on disabled (transitions 7, 9, 10, 12).
    DisableVoltage,
    /// 0x0002: to Quick stop active (transition 11), or Switch on disabled (7, 10).
    QuickStop,
    /// 0x0080: fault reset (transition 15 on the rising edge of bit 7).
    FaultReset,
}

impl Controlword {
    /// The word on the wire.
    pub fn bits(self) -> u16 {
        match self {
            Self::Shutdown => 0x0006,
            Self::SwitchOn => 0x0007,
            Self::EnableOperation => 0x000F,
            Self::DisableVoltage => 0x0000,
            Self::QuickStop => 0x0002,
            Self::FaultReset => 0x0080,
        }
    }
}

/// What the master wants of the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// Operation enabled (torque follows the set-point).
    Enabled,
    /// Quick stop: Operation enabled -> Quick stop active; elsewhere, no power.
    QuickStop,
    /// Switched on: powered, no torque (the brakes hold), one command from Operation enabled.
    SwitchedOn,
    /// Switch on disabled (no power).
    Disabled,
}

/// The master's side of one drive's state machine: the command of each cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Drive {
    target: Target,
    /// A fault reset was requested and not yet sent with its rising edge.
    reset_requested: bool,
    /// The last command sent.
    last: Controlword,
}

impl Default for Drive {
    fn default() -> Self {
        Self::new()
    }
}

impl Drive {
    /// Targets [`Target::Disabled`]; the first command is disable voltage.
    pub fn new() -> Self {
        Self {
            target: Target::Disabled,
            reset_requested: false,
            last: Controlword::DisableVoltage,
        }
    }

    /// Sets what to move towards from the next [`Drive::step`] on.
    pub fn set_target(&mut self, target: Target) {
        self.target = target;
    }

    /// The current target.
    pub fn target(&self) -> Target {
        self.target
    }

    /// Asks for one fault reset: sent (as a rising edge of bit 7) the next time the drive
    /// reports Fault; never sent without this request.
    pub fn request_fault_reset(&mut self) {
        self.reset_requested = true;
    }

    /// The command for a drive reporting `state`.
    pub fn step(&mut self, state: State) -> Controlword {
        use Controlword as C;
        let cmd = match (state, self.target) {
            (State::Fault, _) if self.reset_requested => {
                if self.last == C::FaultReset {
                    // Edge sent; the drive leaves Fault when it accepts it. Send it again
                    // only after a low level (a new request).
                    self.reset_requested = false;
                    C::DisableVoltage
                } else if self.last.bits() & 0x80 == 0 {
                    C::FaultReset
                } else {
                    C::DisableVoltage
                }
            }
            // In Fault, without a request: hold bit 7 low, never reset by itself.
            (State::Fault | State::FaultReactionActive | State::NotReadyToSwitchOn, _) => {
                C::DisableVoltage
            }
            (_, Target::Disabled) => C::DisableVoltage,
            (State::OperationEnabled | State::QuickStopActive, Target::QuickStop) => C::QuickStop,
            // Not powered (or about to be): a quick stop request leaves it unpowered.
            (_, Target::QuickStop) => C::DisableVoltage,
            (State::SwitchOnDisabled, Target::Enabled | Target::SwitchedOn) => C::Shutdown,
            (State::ReadyToSwitchOn, Target::Enabled | Target::SwitchedOn) => C::SwitchOn,
            (State::SwitchedOn | State::OperationEnabled, Target::Enabled) => C::EnableOperation,
            // Disable operation (Operation enabled -> Switched on), or stay there.
            (State::SwitchedOn | State::OperationEnabled, Target::SwitchedOn) => C::SwitchOn,
            // A quick stop (the drive's own or an earlier one) is left only through Switch on
            // disabled: disable voltage, then the enable sequence again.
            (State::QuickStopActive, Target::Enabled | Target::SwitchedOn) => C::DisableVoltage,
        };
        self.last = cmd;
        cmd
    }
}

/// The shutdown order on every exit path: quick stop first (the drive brakes with its quick
/// stop deceleration), then disable voltage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShutdownPhase {
    /// Quick stop sent, waiting for Quick stop active or an unpowered state.
    QuickStop,
    /// Disable voltage sent, waiting for Switch on disabled (or any unpowered state).
    DisableVoltage,
    /// Done: every drive is unpowered (or the steps timed out).
    Done,
}

/// The shutdown sequence of all drives: [`ShutdownPhase::QuickStop`] until every drive is in
/// Quick stop active or unpowered (or `phase_cycles` passed), then
/// [`ShutdownPhase::DisableVoltage`] until every drive is unpowered (or `phase_cycles`
/// passed), then [`ShutdownPhase::Done`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shutdown {
    phase: ShutdownPhase,
    cycles_in_phase: u32,
    phase_cycles: u32,
}

/// Unpowered: no torque whatever the set-point.
fn unpowered(s: State) -> bool {
    matches!(
        s,
        State::NotReadyToSwitchOn | State::SwitchOnDisabled | State::ReadyToSwitchOn | State::Fault
    )
}

impl Shutdown {
    /// Starts with the quick stop; each phase lasts at most `phase_cycles` cycles (>= 1).
    pub fn new(phase_cycles: u32) -> Self {
        Self {
            phase: ShutdownPhase::QuickStop,
            cycles_in_phase: 0,
            phase_cycles: phase_cycles.max(1),
        }
    }

    /// The phase whose command to send now.
    pub fn phase(&self) -> ShutdownPhase {
        self.phase
    }

    /// The command of the current phase for every drive.
    pub fn command(&self) -> Controlword {
        match self.phase {
            ShutdownPhase::QuickStop => Controlword::QuickStop,
            ShutdownPhase::DisableVoltage | ShutdownPhase::Done => Controlword::DisableVoltage,
        }
    }

    /// The drives answered the last command with `states`: advances the phase.
    pub fn observe(&mut self, states: &[State]) -> ShutdownPhase {
        self.cycles_in_phase += 1;
        let timed_out = self.cycles_in_phase >= self.phase_cycles;
        let next = match self.phase {
            ShutdownPhase::QuickStop
                if timed_out
                    || states
                        .iter()
                        .all(|s| *s == State::QuickStopActive || unpowered(*s)) =>
            {
                ShutdownPhase::DisableVoltage
            }
            ShutdownPhase::DisableVoltage if timed_out || states.iter().all(|s| unpowered(*s)) => {
                ShutdownPhase::Done
            }
            p => p,
        };
        if next != self.phase {
            self.phase = next;
            self.cycles_in_phase = 0;
        }
        self.phase
    }
}

/// A simulated CiA 402 drive's state machine (the slave's side), for the virtual drive and
/// tests: applies a controlword to a state as a drive does.
pub fn drive_transition(state: State, cw: u16, fault_edge: bool) -> State {
    use State as S;
    // Fault reset: rising edge of bit 7.
    if state == S::Fault {
        return if fault_edge {
            S::SwitchOnDisabled
        } else {
            S::Fault
        };
    }
    if matches!(state, S::FaultReactionActive) {
        return S::Fault;
    }
    if state == S::NotReadyToSwitchOn {
        return S::SwitchOnDisabled;
    }
    let (eo, qs, ev, so) = (cw & 8 != 0, cw & 4 != 0, cw & 2 != 0, cw & 1 != 0);
    if !ev {
        return S::SwitchOnDisabled; // disable voltage: 7, 9, 10, 12
    }
    if !qs {
        // Quick stop: from Operation enabled to Quick stop active (11); from Ready / Switched
        // on to Switch on disabled (7, 10). The drive stays in Quick stop active (option code
        // 5 or 6) until disable voltage.
        return match state {
            S::OperationEnabled | S::QuickStopActive => S::QuickStopActive,
            _ => S::SwitchOnDisabled,
        };
    }
    match (state, so, eo) {
        (S::QuickStopActive, _, _) => S::QuickStopActive,
        (_, false, _) => S::ReadyToSwitchOn, // shutdown: 2, 6, 8
        (S::SwitchOnDisabled, true, _) => S::SwitchOnDisabled,
        (S::ReadyToSwitchOn, true, _) => S::SwitchedOn, // 3
        (S::SwitchedOn, true, true) => S::OperationEnabled, // 4
        (S::OperationEnabled, true, false) => S::SwitchedOn, // 5
        (s, _, _) => s,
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
    fn when_decoding_the_table_rows_expect_each_state_whatever_the_dont_care_bits() {
        let rows: [(u16, u16, State); 8] = [
            (0x4F, 0x00, State::NotReadyToSwitchOn),
            (0x4F, 0x40, State::SwitchOnDisabled),
            (0x6F, 0x21, State::ReadyToSwitchOn),
            (0x6F, 0x23, State::SwitchedOn),
            (0x6F, 0x27, State::OperationEnabled),
            (0x6F, 0x07, State::QuickStopActive),
            (0x4F, 0x0F, State::FaultReactionActive),
            (0x4F, 0x08, State::Fault),
        ];
        for (mask, value, state) in rows {
            // Every statusword of the row: all don't-care bits, exhaustively.
            let mut n = 0;
            for sw in (0..=u16::MAX).filter(|sw| sw & mask == value) {
                assert_eq!(State::from_statusword(sw), state, "sw {sw:#06x}");
                n += 1;
            }
            assert!(n >= 512);
        }
    }

    #[test]
    fn when_encoding_a_state_expect_it_decodes_back() {
        for s in ALL {
            assert_eq!(State::from_statusword(s.statusword()), s);
            assert_eq!(State::from_statusword(s.statusword() | 0xFF80), s);
        }
    }

    #[test]
    fn when_enabling_from_switch_on_disabled_expect_shutdown_switch_on_enable_operation() {
        let mut sut = Drive::new();
        sut.set_target(Target::Enabled);
        let mut s = State::SwitchOnDisabled;
        let mut cmds = Vec::new();
        for _ in 0..5 {
            let c = sut.step(s);
            cmds.push(c);
            s = drive_transition(s, c.bits(), false);
        }
        assert_eq!(
            cmds[..3],
            [
                Controlword::Shutdown,
                Controlword::SwitchOn,
                Controlword::EnableOperation
            ]
        );
        assert_eq!(s, State::OperationEnabled);
        assert_eq!(cmds[3], Controlword::EnableOperation, "held while enabled");
    }

    #[test]
    fn when_targeting_switched_on_expect_it_held_there_then_one_command_to_enable() {
        let mut sut = Drive::new();
        sut.set_target(Target::SwitchedOn);
        let mut s = State::SwitchOnDisabled;
        for _ in 0..6 {
            s = drive_transition(s, sut.step(s).bits(), false);
        }
        assert_eq!(s, State::SwitchedOn, "held in Switched on: no torque");
        sut.set_target(Target::Enabled);
        assert_eq!(sut.step(s), Controlword::EnableOperation);
        s = drive_transition(s, Controlword::EnableOperation.bits(), false);
        assert_eq!(s, State::OperationEnabled);
        // And back: disable operation, not a loss of power.
        sut.set_target(Target::SwitchedOn);
        assert_eq!(sut.step(s), Controlword::SwitchOn);
        assert_eq!(
            drive_transition(s, Controlword::SwitchOn.bits(), false),
            State::SwitchedOn
        );
    }

    #[test]
    fn when_the_drive_is_in_fault_expect_no_reset_unless_requested_then_one_rising_edge() {
        let mut sut = Drive::new();
        sut.set_target(Target::Enabled);
        for _ in 0..100 {
            assert_eq!(sut.step(State::Fault), Controlword::DisableVoltage);
        }
        sut.request_fault_reset();
        assert_eq!(sut.step(State::Fault), Controlword::FaultReset, "the edge");
        // The drive has not left Fault yet: bit 7 low again, and no second reset by itself.
        for _ in 0..10 {
            assert_eq!(sut.step(State::Fault), Controlword::DisableVoltage);
        }
        // After the reset the enable sequence runs again.
        assert_eq!(sut.step(State::SwitchOnDisabled), Controlword::Shutdown);
    }

    #[test]
    fn when_a_reset_is_requested_after_a_high_bit7_expect_a_low_level_first() {
        let mut sut = Drive::new();
        sut.request_fault_reset();
        sut.last = Controlword::FaultReset;
        assert_eq!(sut.step(State::Fault), Controlword::DisableVoltage);
    }

    #[test]
    fn when_quick_stopping_expect_quick_stop_while_powered_and_disable_voltage_otherwise() {
        let mut sut = Drive::new();
        sut.set_target(Target::QuickStop);
        assert_eq!(sut.step(State::OperationEnabled), Controlword::QuickStop);
        assert_eq!(sut.step(State::QuickStopActive), Controlword::QuickStop);
        assert_eq!(sut.step(State::SwitchedOn), Controlword::DisableVoltage);
        sut.set_target(Target::Disabled);
        for s in ALL {
            assert_eq!(sut.step(s), Controlword::DisableVoltage, "{s:?}");
        }
    }

    #[test]
    fn when_the_drive_left_operation_by_quick_stop_expect_no_reenable_without_disable_first() {
        let mut sut = Drive::new();
        sut.set_target(Target::Enabled);
        assert_eq!(
            sut.step(State::QuickStopActive),
            Controlword::DisableVoltage
        );
    }

    #[test]
    fn when_shutting_down_expect_quick_stop_then_disable_voltage_then_done() {
        let mut sut = Shutdown::new(100);
        assert_eq!(sut.command(), Controlword::QuickStop);
        let mut s = [State::OperationEnabled; 3];
        let mut order = vec![sut.command()];
        while sut.phase() != ShutdownPhase::Done {
            for d in &mut s {
                *d = drive_transition(*d, sut.command().bits(), false);
            }
            sut.observe(&s);
            if order.last() != Some(&sut.command()) {
                order.push(sut.command());
            }
        }
        assert_eq!(
            order,
            [Controlword::QuickStop, Controlword::DisableVoltage],
            "in order"
        );
        assert_eq!(s, [State::SwitchOnDisabled; 3]);
    }

    #[test]
    fn when_a_drive_never_answers_expect_the_shutdown_to_end_after_its_phase_timeouts() {
        let mut sut = Shutdown::new(3);
        let stuck = [State::OperationEnabled];
        let mut n = 0;
        while sut.observe(&stuck) != ShutdownPhase::Done {
            n += 1;
            assert!(n < 10);
        }
        assert_eq!(n, 5, "3 cycles of quick stop, then 3 of disable voltage");
    }
}
