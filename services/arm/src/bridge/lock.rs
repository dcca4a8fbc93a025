//! The bridge's transitions around GRBL's alarm lock, kept beside the
//! rest of its state machine: at connect a board in Alarm is refused, or
//! homed with `arm.home = true` (see [`crate::homing`]); in service an
//! `ALARM:n` abandons the motion, is published with its code and asked of
//! the watchdog as a STOP, and every motion is refused while the board
//! stays in Alarm, which it does until someone unlocks it by hand.

use detangle_shared::grbl::alarm_meaning;
use detangle_shared::messages::StopCause;
use tracing::{error, info, warn};

use super::Bridge;
use crate::grbl::{MachineState, SOFT_RESET, Status};
use crate::homing::{self, HomingSettings, Stage};

/// GRBL's message after a hard or soft limit: it answers nothing, not even
/// `?`, until reset, and comes back from the reset in Alarm.
const RESET_TO_CONTINUE: &str = "MSG:Reset to continue";
/// GRBL's message that it is locked in Alarm.
const ALARM_LOCK: &str = "MSG:'$H'|'$X' to unlock";

impl Bridge {
    /// Stops the bridge for good with `reason` (the run loop exits with it).
    pub(super) fn refuse(&mut self, reason: String) {
        error!(reason, "the arm bridge cannot go on");
        self.refusal.get_or_insert(reason);
    }

    /// `ALARM:code`: a homing cycle failed, or the board stopped in service.
    pub(super) fn on_alarm(&mut self, code: u16, now_ns: u64) {
        self.in_alarm = true;
        if matches!(self.stage, Stage::Cycle { .. }) {
            self.refuse(homing::homing_alarm(code));
            return;
        }
        let running = self
            .plan
            .as_ref()
            .and_then(|p| p.first_unreached())
            .map(|j| j.line());
        error!(
            code,
            meaning = alarm_meaning(code),
            running = running.as_deref().unwrap_or("none"),
            "GRBL alarm: motion refused until the board is unlocked by hand"
        );
        self.alarm = code;
        if self.connected {
            self.alarm_untaken = Some(code);
        }
        self.abandon(StopCause::None, now_ns);
        self.publish(now_ns, false);
    }

    /// A bracketed message from GRBL.
    pub(super) fn on_message(&mut self, message: &str) {
        info!(message, "GRBL message");
        if message == ALARM_LOCK {
            self.in_alarm = true;
        } else if message == RESET_TO_CONTINUE && !self.resetting {
            // Locked up after a limit: reset it to be heard again. The reset
            // leaves it in Alarm; it unlocks nothing.
            warn!(
                "GRBL waits for a reset after a limit alarm: soft reset, the board stays in Alarm"
            );
            self.output.push(SOFT_RESET);
            self.resetting = true;
        } else if let Stage::Build { force_origin } = &mut self.stage
            && let Some(forced) = homing::forces_origin(message)
        {
            *force_origin = Some(forced);
        }
    }

    /// The board's `$$` fits the configuration: refuse it in Alarm, or
    /// connect, or with `arm.home` go on to homing.
    pub(super) fn settings_fit(&mut self, now_ns: u64) {
        if !self.home {
            if self.in_alarm {
                self.refuse(homing::ALARM_AT_CONNECT.into());
            } else {
                self.connect(now_ns);
            }
            return;
        }
        if let Err(reason) = HomingSettings::read(&self.board) {
            self.refuse(reason);
            return;
        }
        self.send_line(homing::BUILD_INFO, now_ns);
        self.stage = Stage::Build { force_origin: None };
    }

    /// `$I` was answered: the build's options decide whether homing gives
    /// detangle's machine space.
    pub(super) fn build_read(&mut self, _now_ns: u64) {
        let Stage::Build { force_origin } = self.stage else {
            return;
        };
        let Ok(settings) = HomingSettings::read(&self.board) else {
            return;
        };
        match settings.check(force_origin.unwrap_or(false)) {
            Ok(expected) => {
                let timeout_s = settings.timeout_s(self.home_timeout_s);
                info!(
                    ?expected,
                    timeout_s,
                    longest_cycle_s = settings.longest_cycle_s(),
                    "homing set up as detangle needs; homing once the watchdog allows"
                );
                self.stage = Stage::Ready {
                    expected,
                    timeout_ns: (timeout_s * 1e9) as u64,
                };
            }
            Err(reason) => self.refuse(reason),
        }
    }

    /// Writes `$H` once GRBL is at rest with every line answered and the
    /// watchdog heard with no STOP but its startup latch; checks the home
    /// position on the first idle report after `$H` was answered.
    pub(super) fn home_when_ready(&mut self, status: &Status, now_ns: u64) {
        match self.stage {
            Stage::Ready {
                expected,
                timeout_ns,
            } => {
                let watchdog_allows = matches!(self.latched, None | Some(StopCause::Startup));
                let at_rest = matches!(status.state, MachineState::Idle | MachineState::Alarm);
                if !watchdog_allows || !at_rest || !self.streamer.all_answered() || self.resetting {
                    return;
                }
                warn!(
                    timeout_s = timeout_ns as f64 / 1e9,
                    "homing ($H): the arm moves to its limit switches"
                );
                self.send_line(homing::HOME, now_ns);
                self.stage = Stage::Cycle {
                    expected,
                    timeout_ns,
                    since_ns: now_ns,
                };
            }
            Stage::Check { expected } if status.state == MachineState::Idle => {
                let p = status.position;
                match homing::check_home([p.x, p.y, p.z], expected) {
                    Ok(()) => {
                        info!(x_mm = p.x, y_mm = p.y, z_mm = p.z, "homed");
                        self.connect(now_ns);
                    }
                    Err(reason) => self.refuse(reason),
                }
            }
            _ => {}
        }
    }

    /// The board is in service.
    fn connect(&mut self, now_ns: u64) {
        info!("the arm is connected");
        self.connected = true;
        self.publish(now_ns, false);
    }

    /// Writes a `$` line of the bridge's own, counted by flow control.
    fn send_line(&mut self, line: &str, now_ns: u64) {
        self.output.extend_from_slice(line.as_bytes());
        self.output.push(b'\n');
        self.streamer.sent(line.into());
        self.last_line_ns = now_ns;
    }
}
