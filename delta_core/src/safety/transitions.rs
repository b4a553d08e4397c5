//! The gate's check of the run's phases (issue 21), one of the safety decisions: every
//! transition the controller announces is checked against the gate's own plan of the run
//! ([`Timeline`], planned from the gate's own first sample: `crate::phases`), adopted when it
//! falls within the tolerance ([`PhasePlan::tolerance_cycles`]), refused otherwise
//! ([`TransitionError`], which the monitor latches as `phase-sequence`). The phases
//! themselves (what the reference is in each) are `crate::phases`; what is accepted is here.

use core::fmt;

use crate::phases::{PhasePlan, RunPhase, Timeline};

impl Timeline {
    /// The gate's check of a transition the controller announced: `to` from cycle `start`
    /// (`stop_requested`: a park may start early; `settled`: the gate's own settle test holds
    /// at `start`). Adopts it (the gate's reference follows the announced instants) or says
    /// why it is refused.
    pub fn check_transition(
        &mut self,
        plan: &PhasePlan,
        to: RunPhase,
        start: u64,
        stop_requested: bool,
        settled: bool,
    ) -> Result<(), TransitionError> {
        let from = self.phase_at(start.saturating_sub(1));
        let near = |expected: u64| start.abs_diff(expected) <= plan.tolerance_cycles(to);
        let refuse = |expected: Option<u64>| {
            Err(TransitionError {
                from,
                to,
                start,
                expected,
                overdue: false,
            })
        };
        if !self.phases {
            return refuse(None);
        }
        match to {
            RunPhase::Hold => refuse(Some(0)),
            RunPhase::Approach => {
                if from == RunPhase::Hold && near(self.k_approach) {
                    let n = self.k_settle - self.k_approach;
                    self.k_approach = start;
                    self.k_settle = start + n;
                    Ok(())
                } else {
                    refuse(Some(self.k_approach))
                }
            }
            RunPhase::Settle => {
                // After the approach by the gate's plan, or up to the tolerance into its own
                // settle test (the controller's approach one grid step longer).
                if !self.settle_announced
                    && matches!(from, RunPhase::Approach | RunPhase::Settle)
                    && near(self.k_settle)
                {
                    self.k_settle = start;
                    self.settle_announced = true;
                    Ok(())
                } else {
                    refuse(Some(self.k_settle))
                }
            }
            RunPhase::Task => {
                let earliest = self.k_settle + plan.settle_cycles;
                if from == RunPhase::Settle && start >= earliest && settled {
                    self.k_task = Some(start);
                    Ok(())
                } else {
                    refuse(Some(earliest))
                }
            }
            RunPhase::Park => {
                let at_end = self.k_task_end().is_some_and(|e| e == start);
                if self.park.is_none() && (at_end || stop_requested) && from != RunPhase::Done {
                    self.start_park(plan, start).map_err(|_| TransitionError {
                        from,
                        to,
                        start,
                        expected: self.k_task_end(),
                        overdue: false,
                    })
                } else {
                    refuse(self.k_task_end())
                }
            }
            RunPhase::Done => match self.park {
                Some(mut p) if from == RunPhase::Park && near(p.k_done) => {
                    p.k_done = start;
                    self.park = Some(p);
                    Ok(())
                }
                p => refuse(p.map(|p| p.k_done)),
            },
        }
    }
}

/// A transition the gate refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TransitionError {
    /// The phase the gate's timeline had.
    pub from: RunPhase,
    /// The phase announced.
    pub to: RunPhase,
    /// The cycle it was announced from (overdue: the command's cycle).
    pub start: u64,
    /// The cycle the gate expected it (`None`: not at all).
    pub expected: Option<u64>,
    /// Not announced at all by `start`, past the expected cycle and the tolerance (the
    /// controller still announced `from`).
    pub overdue: bool,
}

impl fmt::Display for TransitionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.overdue {
            write!(
                f,
                "the controller had not announced {} by cycle {} (still {})",
                self.to, self.start, self.from
            )?;
        } else {
            write!(
                f,
                "the controller announced {} from cycle {} after {}",
                self.to, self.start, self.from
            )?;
        }
        match self.expected {
            Some(e) => write!(f, "; the gate's plan expected it at cycle {e}"),
            None => write!(f, "; the gate's plan has no such transition"),
        }
    }
}
