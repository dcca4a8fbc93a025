//! The watchdog: subscribes to the force samples directly (never through the
//! controller) and latches a STOP the moment a sample reaches F_T, a sample
//! is invalid, or samples stop arriving.
//!
//! This crate holds the decision and its loop and nothing else: its binary
//! links no image, camera or controller code.
#![deny(missing_docs)]

pub mod decision;

use std::error::Error;
use std::time::{Duration, Instant};

use detangle_shared::clock;
use detangle_shared::ipc;
use detangle_shared::messages::{ClearRefusal, SafetyState, Stamper, StopCause};
use detangle_shared::process::Context;

use decision::{Limits, State, Watchdog};

/// How long the loop sleeps between looks at the force topic.
const POLL: Duration = Duration::from_micros(200);

/// Runs the watchdog until shutdown.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let config = &ctx.config;
    let limits = Limits {
        pain_threshold_n: config.session.pain_threshold_n,
        range_n: config.sensor.range_n,
        stale_after_ns: config.stale_after_ns(),
    };
    let publish_every = Duration::from_secs_f64(1.0 / config.watchdog.publish_hz);
    let forces = ipc::subscriber(&ctx.node, &ipc::FORCE)?;
    let safety = ipc::publisher(&ctx.node, &ipc::SAFETY)?;
    let mut stamper = Stamper::default();
    let mut watchdog = Watchdog::new(limits);
    let mut last_published = Instant::now();
    tracing::info!(
        pain_threshold_n = limits.pain_threshold_n,
        stale_after_ms = limits.stale_after_ns as f64 / 1e6,
        "watching"
    );
    ipc::send(&safety, safety_state(watchdog.state(), &mut stamper));

    while !ctx.shutdown.requested() {
        let before = watchdog.state();
        let mut trip = None;
        ipc::drain(&forces, |sample| trip = trip.or(watchdog.on_sample(sample)));
        let trip = trip.or_else(|| watchdog.on_tick(clock::now_ns()));
        if trip.is_some() || watchdog.state() != before || last_published.elapsed() >= publish_every
        {
            ipc::send(&safety, safety_state(watchdog.state(), &mut stamper));
            last_published = Instant::now();
        }
        if let Some(trip) = trip {
            tracing::warn!(
                cause = trip.cause.describe(),
                force_n = trip.force_n,
                latency_us = clock::since_ns(trip.at_ns) / 1000,
                "STOP latched"
            );
        } else if before == State::Unarmed && watchdog.state() == State::Armed {
            tracing::info!("armed: force samples are flowing");
        }
        ctx.heartbeat.tick();
        std::thread::sleep(POLL);
    }
    tracing::info!(
        longest_gap_ms = watchdog.longest_gap_ns() as f64 / 1e6,
        stale_after_ms = limits.stale_after_ns as f64 / 1e6,
        "watchdog done"
    );
    Ok(())
}

fn safety_state(state: State, stamper: &mut Stamper) -> SafetyState {
    let (latched, cause, force_n, sample_timestamp_ns) = match state {
        State::Unarmed => (true, StopCause::StaleSamples, 0.0, 0),
        State::Armed => (false, StopCause::None, 0.0, 0),
        State::Latched(trip) => (true, trip.cause, trip.force_n, trip.at_ns),
    };
    SafetyState {
        stamp: stamper.stamp(),
        latched,
        cause,
        force_n,
        sample_timestamp_ns,
        clear_request: 0,
        clear_refusal: ClearRefusal::None,
    }
}
