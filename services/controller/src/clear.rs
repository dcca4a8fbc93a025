//! Clearing a STOP after a stroke: asking the watchdog to clear it until
//! it does (the force must first stay calm for its dwell time), and
//! withdrawing a brush snagged in the hair, whose pull keeps the clear away,
//! under the watchdog's leave.

use std::time::{Duration, Instant};

use detangle_shared::ipc;
use detangle_shared::messages::{
    ArmPhase, ClearRefusal, ClearRequest, MotionKind, Role, SessionOutcome,
};

use crate::{Halt, MotionEnd, Session};

/// How often a clear request is repeated while the watchdog refuses it.
const CLEAR_RETRY: Duration = Duration::from_millis(100);
/// How long the pull must have kept a clear away before the brush counts as
/// snagged and is withdrawn: the arm has come to rest (braking takes well
/// under a second) and the pull has settled, so that the withdrawal's
/// "never rising" starts from a pull that is no longer changing.
const SNAGGED_AFTER: Duration = Duration::from_secs(1);
/// How often a withdrawal the arm bridge refused (its stop thread had not
/// yet seen the watchdog's leave) is asked again.
const WITHDRAW_TRIES: u32 = 5;

impl Session<'_> {
    /// Waits until no STOP is latched and the arm bridge is idle, asking the
    /// watchdog to clear its STOP meanwhile and repeating the request while
    /// it refuses (the force must first stay calm for the dwell time). A
    /// restarted watchdog starts latched and a dead one leaves the arm
    /// stopped, so both are waited out here. Gives up after
    /// `controller.clear_timeout_s`, naming the last reason.
    pub(crate) fn settle(&mut self) -> Result<(), Halt> {
        let timeout = Duration::from_secs_f64(self.config().controller.clear_timeout_s);
        let mut deadline = Instant::now() + timeout;
        let mut asked: Option<(u64, Instant)> = None;
        let mut refusal = ClearRefusal::None;
        let mut withdrawn = false;
        let mut too_high_since: Option<Instant> = None;
        loop {
            if self.idle_step() {
                return Err(Halt::Interrupted);
            }
            let latched = self.view.safety.is_some_and(|s| s.latched);
            if !latched && self.view.arm_ready() {
                return Ok(());
            }
            if let Some(cause) = self.view.latched().filter(|c| c.operator_clears()) {
                // The operator's stop or an arm alarm: a person clears it.
                let why = format!(
                    "{}: only the operator's `detangle clear` clears it",
                    cause.describe()
                );
                return Err(Halt::Outcome(SessionOutcome::Stopped, why));
            }
            if refusal != ClearRefusal::ForceTooHigh {
                too_high_since = None;
            } else if too_high_since.is_none() {
                too_high_since = Some(Instant::now());
            }
            let stopped = self.view.arm.is_some_and(|a| a.phase == ArmPhase::Stopped);
            let snagged = too_high_since.is_some_and(|t| t.elapsed() >= SNAGGED_AFTER);
            if latched && stopped && !withdrawn && snagged {
                // Still pulling after the STOP: the brush is snagged, and no
                // clear comes while it pulls. Withdrawn once, with leave.
                withdrawn = true;
                if self.withdraw() == MotionEnd::Interrupted {
                    return Err(Halt::Interrupted);
                }
                // The withdrawal takes its time; the wait for a clear starts again.
                deadline = Instant::now() + timeout;
                asked = None;
                continue;
            }
            if let Some(safety) = self.view.safety
                && asked.is_some_and(|(sequence, _)| safety.clear_request == sequence)
                && safety.clear_refusal != refusal
                && safety.clear_refusal != ClearRefusal::None
            {
                refusal = safety.clear_refusal;
                if refusal == ClearRefusal::WithdrawalStopped {
                    // Only the operator clears after a stopped withdrawal.
                    let why = format!(
                        "the watchdog would not clear the STOP: {}",
                        refusal.describe()
                    );
                    return Err(Halt::Outcome(SessionOutcome::Stopped, why));
                }
                tracing::info!(reason = refusal.describe(), "clear refused; asking again");
            }
            if Instant::now() > deadline {
                let why = if latched {
                    format!(
                        "the watchdog would not clear the STOP: {}",
                        refusal.describe()
                    )
                } else if let Some(arm) = self.view.arm.filter(|a| a.phase == ArmPhase::Stopped) {
                    format!("the arm stays stopped: {}", arm.stop_cause.describe())
                } else {
                    "the arm bridge did not become idle".to_string()
                };
                return Err(Halt::Outcome(SessionOutcome::Stopped, why));
            }
            if latched && asked.is_none_or(|(_, at)| at.elapsed() >= CLEAR_RETRY) {
                asked = Some((self.ask_clear(false), Instant::now()));
            }
        }
    }

    /// Asks the watchdog's leave to withdraw a snagged brush and, once
    /// given, has the arm bridge back it out slowly while the STOP stays
    /// latched. The watchdog ends the leave, with a STOP, if the pull rises.
    fn withdraw(&mut self) -> MotionEnd {
        let sequence = self.ask_clear(true);
        let asked = Instant::now();
        let answer = loop {
            if self.idle_step() {
                return MotionEnd::Interrupted;
            }
            match self.view.safety {
                Some(s) if s.clear_request == sequence => break s,
                _ if asked.elapsed() > CLEAR_RETRY * 10 => {
                    tracing::warn!("the watchdog did not answer the withdrawal request");
                    return MotionEnd::Fault;
                }
                _ => {}
            }
        };
        if !answer.withdraw_allowed {
            tracing::warn!(
                reason = answer.clear_refusal.describe(),
                "the watchdog refused to let the brush be withdrawn"
            );
            return MotionEnd::Stopped(answer.cause);
        }
        tracing::warn!("the brush is snagged: withdrawing it slowly while the STOP stays latched");
        let z = self.view.arm.map_or(0.0, |a| a.z_mm);
        let mut end = self.run_motion(MotionKind::Retract, z, z, true);
        for _ in 1..WITHDRAW_TRIES {
            // Refused before the bridge's stop thread saw the leave: asked again.
            let still_allowed = self.view.safety.is_some_and(|s| s.withdraw_allowed);
            if !matches!(end, MotionEnd::Stopped(_)) || !still_allowed {
                break;
            }
            std::thread::sleep(CLEAR_RETRY / 5);
            end = self.run_motion(MotionKind::Retract, z, z, true);
        }
        match end {
            MotionEnd::Done => tracing::info!("the brush is withdrawn"),
            MotionEnd::Stopped(cause) => tracing::warn!(
                cause = cause.describe(),
                "the withdrawal was stopped; the brush stays where it is"
            ),
            MotionEnd::Fault | MotionEnd::Interrupted => {}
        }
        end
    }

    /// Asks the watchdog to clear its STOP, or with `withdraw` for leave to
    /// withdraw a snagged brush while it stays latched; returns the
    /// request's sequence number, which the watchdog's answer names.
    fn ask_clear(&mut self, withdraw: bool) -> u64 {
        let stamp = self.clears.stamp();
        let request = ClearRequest {
            stamp,
            requester: Role::Controller,
            withdraw,
        };
        ipc::send(&self.ports.clears, request);
        ipc::notify(&self.ports.requests_rung);
        stamp.sequence
    }
}
