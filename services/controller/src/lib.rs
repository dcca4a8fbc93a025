//! The controller: takes the camera's curl ratio, runs Algorithm 1 stroke by
//! stroke through the arm bridge, reads each stroke's peak force from the
//! force samples, and stops when the finish test of eq. (4) holds.
//!
//! It is not on the stop path: the watchdog stops the arm without it. It only
//! notices a STOP and ends the session.
#![deny(missing_docs)]

pub mod algorithm;

use std::error::Error;
use std::time::{Duration, Instant};

use detangle_shared::clock;
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    ArmPhase, ArmState, CurlEstimate, ForceSample, MotionKind, SafetyState, SessionOutcome,
    Stamper, StopCause, StrokeCommand, StrokeReport,
};
use detangle_shared::process::Context;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::port_factory::PortFactory as _;

use algorithm::Brushing;

const POLL: Duration = Duration::from_millis(1);

/// The controller's ports.
struct Ports {
    curl: Subscriber<Service, CurlEstimate, ()>,
    forces: Subscriber<Service, ForceSample, ()>,
    arm: Subscriber<Service, ArmState, ()>,
    safety: Subscriber<Service, SafetyState, ()>,
    commands: Publisher<Service, StrokeCommand, ()>,
    reports: Publisher<Service, StrokeReport, ()>,
}

/// The latest of everything the controller listens to.
#[derive(Default)]
struct View {
    curl: Option<CurlEstimate>,
    arm: Option<ArmState>,
    safety: Option<SafetyState>,
    peak_n: f64,
    samples: u64,
}

impl View {
    fn update(&mut self, ports: &Ports) {
        ipc::drain(&ports.curl, |c| self.curl = Some(*c));
        ipc::drain(&ports.safety, |s| self.safety = Some(*s));
        ipc::drain(&ports.arm, |a| self.arm = Some(*a));
        ipc::drain(&ports.forces, |f| {
            self.samples += 1;
            self.peak_n = self.peak_n.max(f.force_n);
        });
    }

    fn latched(&self) -> Option<StopCause> {
        self.safety.filter(|s| s.latched).map(|s| s.cause)
    }
}

/// How one motion ended.
enum MotionEnd {
    Done,
    Stopped(StopCause),
    Fault,
    /// SIGINT/SIGTERM arrived; the arm bridge stops the arm on its own shutdown.
    Interrupted,
}

/// Runs one brushing session, then idles until shutdown.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let command_service = ipc::open(&ctx.node, &ipc::STROKE_COMMAND)?;
    let ports = Ports {
        curl: ipc::subscriber(&ctx.node, &ipc::CURL)?,
        forces: ipc::subscriber(&ctx.node, &ipc::FORCE)?,
        arm: ipc::subscriber(&ctx.node, &ipc::ARM_STATE)?,
        safety: ipc::subscriber(&ctx.node, &ipc::SAFETY)?,
        commands: ipc::publisher(&ctx.node, &ipc::STROKE_COMMAND)?,
        reports: ipc::publisher(&ctx.node, &ipc::STROKE_REPORT)?,
    };
    let mut view = View::default();

    // Ready: the curl ratio is known, the arm bridge listens and is idle, the
    // watchdog is armed and force samples flow.
    let mut waiting_since = Instant::now();
    loop {
        if ctx.shutdown.requested() {
            return Ok(());
        }
        ctx.heartbeat.tick();
        view.update(&ports);
        let arm_idle = view.arm.is_some_and(|a| a.phase == ArmPhase::Idle);
        let listening = command_service.dynamic_config().number_of_subscribers() > 0;
        if view.curl.is_some()
            && arm_idle
            && listening
            && view.latched().is_none()
            && view.samples > 0
        {
            break;
        }
        if waiting_since.elapsed() > Duration::from_secs(5) {
            tracing::info!(
                curl = view.curl.is_some(),
                arm_idle,
                watchdog_armed = view.safety.is_some() && view.latched().is_none(),
                force_samples = view.samples,
                "waiting to start"
            );
            waiting_since = Instant::now();
        }
        std::thread::sleep(POLL);
    }

    let curl_ratio = view.curl.map(|c| c.curl_ratio).unwrap_or_default();
    let mut brushing = Brushing::new(curl_ratio, &ctx.config.controller, &ctx.config.session);
    let mut stamper = Stamper::default();
    let mut report_stamper = Stamper::default();
    let session_start = clock::now_ns();
    tracing::info!(
        curl_ratio,
        first_fraction = brushing.next_stroke().fraction,
        "session starts"
    );

    loop {
        let planned = brushing.next_stroke();
        let command = StrokeCommand {
            stamp: stamper.stamp(),
            stroke: planned.stroke,
            kind: MotionKind::Stroke,
            start_z_mm: planned.start_z_mm,
            end_z_mm: planned.end_z_mm,
            feed_mm_per_min: ctx.config.controller.feed_mm_per_min,
        };
        let end = carry_out(ctx, &ports, &mut view, command);
        let peak_n = view.peak_n;
        let elapsed = clock::since_ns(session_start);
        let (decision, stopped, stop_cause) = match end {
            MotionEnd::Done => (brushing.complete(peak_n), false, StopCause::None),
            MotionEnd::Stopped(cause) => (
                algorithm::Decision {
                    next_fraction: planned.fraction,
                    outcome: SessionOutcome::Stopped,
                },
                true,
                cause,
            ),
            MotionEnd::Fault => (
                algorithm::Decision {
                    next_fraction: planned.fraction,
                    outcome: SessionOutcome::ArmFault,
                },
                false,
                StopCause::None,
            ),
            MotionEnd::Interrupted => {
                tracing::info!(stroke = planned.stroke, "shut down during the stroke");
                return Ok(());
            }
        };
        tracing::info!(
            stroke = planned.stroke,
            fraction = planned.fraction,
            peak_n,
            stopped,
            next_fraction = decision.next_fraction,
            outcome = decision.outcome.describe(),
            "stroke done"
        );
        if decision.outcome == SessionOutcome::Finished
            || decision.outcome == SessionOutcome::StrokeLimit
        {
            let park = StrokeCommand {
                stamp: stamper.stamp(),
                stroke: planned.stroke + 1,
                kind: MotionKind::Park,
                start_z_mm: brushing.park_z_mm(),
                end_z_mm: brushing.park_z_mm(),
                feed_mm_per_min: ctx.config.controller.feed_mm_per_min,
            };
            if let MotionEnd::Interrupted = carry_out(ctx, &ports, &mut view, park) {
                return Ok(());
            }
        }
        ipc::send(
            &ports.reports,
            StrokeReport {
                stamp: report_stamper.stamp(),
                stroke: planned.stroke,
                start_fraction: planned.fraction,
                peak_force_n: peak_n,
                stopped,
                next_fraction: decision.next_fraction,
                session_elapsed_ns: elapsed,
                outcome: decision.outcome,
                stop_cause,
            },
        );
        if decision.outcome != SessionOutcome::Brushing {
            tracing::info!(outcome = decision.outcome.describe(), "session over");
            break;
        }
    }

    while !ctx.shutdown.requested() {
        ctx.heartbeat.tick();
        view.update(&ports);
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// Sends one motion and follows it to its end, measuring the peak force on the way.
fn carry_out(
    ctx: &mut Context,
    ports: &Ports,
    view: &mut View,
    command: StrokeCommand,
) -> MotionEnd {
    let timeout = Duration::from_secs_f64(ctx.config.controller.motion_timeout_s);
    view.update(ports);
    view.peak_n = f64::NEG_INFINITY;
    ipc::send(&ports.commands, command);
    let sent = Instant::now();
    loop {
        if ctx.shutdown.requested() {
            return MotionEnd::Interrupted;
        }
        ctx.heartbeat.tick();
        view.update(ports);
        if let Some(cause) = view.latched() {
            return MotionEnd::Stopped(cause);
        }
        if let Some(arm) = view.arm.filter(|a| a.stroke == command.stroke) {
            match arm.phase {
                ArmPhase::Idle => return MotionEnd::Done,
                ArmPhase::Stopped => return MotionEnd::Stopped(arm.stop_cause),
                ArmPhase::Fault | ArmPhase::Connecting => return MotionEnd::Fault,
                ArmPhase::Approaching | ArmPhase::Stroking | ArmPhase::Retracting => {}
            }
        }
        if sent.elapsed() > timeout {
            tracing::warn!(
                stroke = command.stroke,
                timeout_s = timeout.as_secs_f64(),
                "arm did not finish the motion"
            );
            return MotionEnd::Fault;
        }
        std::thread::sleep(POLL);
    }
}
