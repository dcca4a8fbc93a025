//! The sensor service: reads the load-cell board on its serial line and
//! publishes every sample, stamped on the host the moment it was read.
//!
//! After the samples of each read are published it rings
//! [`ipc::FORCE_EVENT`] once, which wakes the watchdog.
//!
//! When the device vanishes the sensor stops publishing (so the watchdog's
//! staleness STOP fires), says so in its log, and reopens with backoff.
#![deny(missing_docs)]

pub mod lines;
pub mod parse;

use std::error::Error;
use std::io::{ErrorKind, Read};
use std::time::Duration;

use detangle_shared::clock;
use detangle_shared::config::SensorConfig;
use detangle_shared::ipc;
use detangle_shared::messages::{ForceSample, Stamper};
use detangle_shared::process::Context;

use lines::{Line, LineSplitter};

/// How long one read waits for bytes before the loop looks around again.
const READ_TIMEOUT: Duration = Duration::from_millis(5);
/// Longest wait between attempts to reopen a vanished device.
const MAX_BACKOFF: Duration = Duration::from_secs(1);

/// Runs the sensor until shutdown.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let publisher = ipc::publisher(&ctx.node, &ipc::FORCE)?;
    let force_event = ipc::notifier(&ctx.node, &ipc::FORCE_EVENT)?;
    let mut stamper = Stamper::default();
    let mut splitter = LineSplitter::default();
    let mut rejected = 0u64;
    let mut buffer = [0u8; 512];
    let config = ctx.config.sensor.clone();

    while !ctx.shutdown.requested() {
        let Some(mut port) = open_with_backoff(&config, ctx) else {
            break;
        };
        splitter.reset();
        tracing::info!(port = %config.port, "load cell open");
        while !ctx.shutdown.requested() {
            ctx.heartbeat.tick();
            match port.read(&mut buffer) {
                Ok(0) => {
                    tracing::warn!(port = %config.port, "load cell closed the line");
                    break;
                }
                Ok(n) => {
                    let read_at = clock::now_ns();
                    let sent_before = stamper.sent();
                    splitter.feed(&buffer[..n], |line| match line {
                        Line::Text(text) => match parse::parse_force(text, config.unit) {
                            Ok(force_n) => ipc::send(
                                &publisher,
                                ForceSample {
                                    stamp: stamper.stamp_at(read_at),
                                    force_n,
                                },
                            ),
                            Err(reason) => {
                                rejected += 1;
                                tracing::debug!(?reason, rejected, "line rejected");
                            }
                        },
                        Line::Overlong => rejected += 1,
                    });
                    // One ring per read, once its samples are all published:
                    // the watchdog sleeps on it.
                    if stamper.sent() > sent_before {
                        ipc::notify(&force_event);
                    }
                }
                Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::Interrupted => {
                }
                Err(e) => {
                    tracing::warn!(port = %config.port, error = %e, "load cell vanished");
                    break;
                }
            }
        }
    }
    tracing::info!(samples = stamper.sent(), rejected, "sensor done");
    Ok(())
}

fn open_with_backoff(config: &SensorConfig, ctx: &Context) -> Option<serialport::TTYPort> {
    let mut backoff = Duration::from_millis(10);
    let mut logged = false;
    while !ctx.shutdown.requested() {
        match serialport::new(&config.port, config.baud)
            .timeout(READ_TIMEOUT)
            .open_native()
        {
            Ok(port) => return Some(port),
            Err(e) => {
                if !logged {
                    tracing::warn!(port = %config.port, error = %e, "cannot open load cell; retrying");
                    logged = true;
                }
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(MAX_BACKOFF);
            }
        }
    }
    None
}
