//! The sensor service: reads the load-cell board on its serial line in the
//! configured format and publishes every sample, stamped on the host the
//! moment it was read, calibrated to newtons.
//!
//! After the samples of each read are published it rings
//! [`ipc::FORCE_EVENT`] once, which wakes the watchdog. Everything on the
//! line that gives no sample is counted by kind and published, with the
//! link's state and the samples lost on the line, in [`SensorHealth`]. A
//! sample the board could not measure (`nan`, `ovf`, a saturated ADC) is
//! counted too, and published as NaN, so the watchdog stops at once.
//!
//! When the device vanishes the sensor says so in its health, stops
//! publishing (so the watchdog's staleness STOP fires), and reopens with
//! backoff; when it is back, samples flow again.

pub mod calibration;
pub mod decode;
pub mod frames;
pub mod lines;
pub mod parse;

use std::error::Error;
use std::io::{ErrorKind, Read};
use std::time::{Duration, Instant};

use detangle_shared::clock;
use detangle_shared::config::SensorConfig;
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{
    ArmState, BadInput, ForceSample, SensorHealth, SensorLink, Stamp, Stamper, TareOutcome,
    TareRequest,
};
use detangle_shared::process::Context;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;

use calibration::{Calibration, CounterGaps};
use decode::{Decoded, Decoder};

/// How long one read waits for bytes before the loop looks around again.
const READ_TIMEOUT: Duration = Duration::from_millis(5);
/// Longest wait between attempts to reopen a vanished device.
const MAX_BACKOFF: Duration = Duration::from_secs(1);
/// How often the health is published when nothing changes.
const HEALTH_PERIOD: Duration = Duration::from_millis(100);
/// A tare gets this much longer than its samples take before it gives up,
/// so it can never end after the controller stopped waiting for it (the
/// controller waits a second more than the samples take).
const TARE_GRACE: Duration = Duration::from_millis(500);

/// Runs the sensor until shutdown.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let config = ctx.config.sensor.clone();
    let mut ingest = Ingest {
        samples: ipc::publisher(&ctx.node, &ipc::FORCE)?,
        force_event: ipc::notifier(&ctx.node, &ipc::FORCE_EVENT)?,
        health_port: ipc::publisher(&ctx.node, &ipc::SENSOR_HEALTH)?,
        tares: ipc::subscriber(&ctx.node, &ipc::TARE_REQUEST)?,
        arm_states: ipc::subscriber(&ctx.node, &ipc::ARM_STATE)?,
        arm: None,
        decoder: Decoder::new(&config),
        calibration: Calibration::new(&config),
        gaps: CounterGaps::default(),
        stamper: Stamper::default(),
        health: SensorHealth {
            stamp: Stamp::default(),
            link: SensorLink::Opening,
            opened: 0,
            samples: 0,
            rejected: [0; BadInput::ALL.len()],
            lost: 0,
            zero: config.zero,
            tare_request_ns: 0,
            tare: TareOutcome::None,
        },
        health_stamper: Stamper::default(),
        last_health: Instant::now(),
        tare_deadline: None,
        tare_time: Duration::from_secs_f64(f64::from(config.tare_samples) / config.rate_hz)
            + TARE_GRACE,
    };
    ingest.publish_health();
    let mut buffer = [0u8; 512];

    while !ctx.shutdown.requested() {
        let Some(mut port) = open_with_backoff(&config, ctx, &mut ingest) else {
            break;
        };
        ingest.decoder.reset();
        ingest.gaps.reset();
        ingest.health.opened += 1;
        ingest.set_link(SensorLink::Open);
        tracing::info!(port = %config.port, format = ?config.format, "load cell open");
        while !ctx.shutdown.requested() {
            ctx.heartbeat.tick();
            ingest.housekeeping();
            match port.read(&mut buffer) {
                Ok(0) => {
                    tracing::warn!(port = %config.port, "load cell closed the line");
                    break;
                }
                Ok(n) => ingest.take(&buffer[..n], clock::now_ns()),
                Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::Interrupted => {
                }
                Err(e) => {
                    tracing::warn!(port = %config.port, error = %e, "load cell vanished");
                    break;
                }
            }
        }
        if let Some(outcome) = ingest.calibration.abandon_tare() {
            ingest.health.tare = outcome;
        }
        ingest.set_link(SensorLink::Vanished);
    }
    let rejected: u64 = ingest.health.rejected.iter().sum();
    tracing::info!(
        samples = ingest.health.samples,
        rejected,
        lost = ingest.health.lost,
        "sensor done"
    );
    Ok(())
}

/// Everything the sensor keeps about its line between reads.
struct Ingest {
    samples: Publisher<Service, ForceSample, ()>,
    force_event: Notifier<Service>,
    health_port: Publisher<Service, SensorHealth, ()>,
    tares: Subscriber<Service, TareRequest, ()>,
    arm_states: Subscriber<Service, ArmState, ()>,
    /// The arm bridge's latest state: a tare is taken only with the arm at
    /// rest clear of the hair.
    arm: Option<ArmState>,
    decoder: Decoder,
    calibration: Calibration,
    gaps: CounterGaps,
    stamper: Stamper,
    health: SensorHealth,
    health_stamper: Stamper,
    last_health: Instant,
    /// When the tare in progress gives up.
    tare_deadline: Option<Instant>,
    /// How long a tare may take: its samples at the configured rate, and
    /// [`TARE_GRACE`].
    tare_time: Duration,
}

impl Ingest {
    /// Publishes the samples of one read, all stamped `read_at`, then rings
    /// the watchdog once.
    fn take(&mut self, bytes: &[u8], read_at: u64) {
        let before = self.health.samples;
        let modulus = self.decoder.counter_modulus();
        let Ingest {
            decoder,
            calibration,
            gaps,
            stamper,
            health,
            samples,
            ..
        } = self;
        decoder.feed(bytes, |decoded| match decoded {
            Decoded::Reading(reading) => {
                let device_counter = match reading.counter {
                    Some(counter) => {
                        gaps.observe(counter, modulus);
                        counter
                    }
                    None => ForceSample::NO_COUNTER,
                };
                let force_n = calibration.newtons(reading.value);
                if let Some(outcome) = calibration.observe(reading.value) {
                    tracing::info!(?outcome, zero = calibration.zero(), "tare");
                    health.tare = outcome;
                    health.zero = calibration.zero();
                }
                ipc::send(
                    samples,
                    ForceSample {
                        stamp: stamper.stamp_at(read_at),
                        force_n,
                        device_counter,
                    },
                );
                health.samples += 1;
            }
            Decoded::NotFinite => {
                health.rejected[BadInput::NotFinite.index()] += 1;
                ipc::send(
                    samples,
                    ForceSample::new(stamper.stamp_at(read_at), f64::NAN),
                );
                health.samples += 1;
            }
            Decoded::Rejected(kind) => {
                health.rejected[kind.index()] += 1;
                tracing::debug!(kind = kind.name(), "input rejected");
            }
        });
        self.health.lost = self.gaps.lost();
        // One ring per read, once its samples are all published: the
        // watchdog sleeps on it.
        if self.health.samples > before {
            ipc::notify(&self.force_event);
        }
    }

    /// Takes tare requests and publishes the health when it is due.
    fn housekeeping(&mut self) {
        let mut requested = None;
        ipc::drain(&self.tares, |request| {
            requested = Some(request.stamp.timestamp_ns)
        });
        ipc::drain(&self.arm_states, |state| self.arm = Some(*state));
        if let Some(requested_ns) = requested {
            self.health.tare_request_ns = requested_ns;
            if !self.arm.is_some_and(|a| a.clear_of_the_hair()) {
                tracing::warn!(
                    arm = ?self.arm.map(|a| (a.phase, a.x_mm)),
                    "tare requested while the arm is not at rest clear of the hair (idle, X within \
                     {} mm of 0); refused",
                    ArmState::CLEAR_X_MM
                );
                self.health.tare = TareOutcome::ArmNotClear;
            } else if self.health.link == SensorLink::Open {
                tracing::info!("tare requested");
                self.calibration.start_tare();
                self.tare_deadline = Some(Instant::now() + self.tare_time);
                self.health.tare = TareOutcome::Running;
            } else {
                tracing::warn!("tare requested while the load cell is not open; refused");
                self.health.tare = TareOutcome::NoSamples;
            }
            self.publish_health();
        }
        if self.tare_deadline.is_some_and(|d| Instant::now() > d) {
            if let Some(outcome) = self.calibration.abandon_tare() {
                tracing::warn!("the tare's samples did not come in time; the zero stays");
                self.health.tare = outcome;
                self.publish_health();
            }
            self.tare_deadline = None;
        }
        if self.last_health.elapsed() >= HEALTH_PERIOD {
            self.publish_health();
        }
    }

    fn set_link(&mut self, link: SensorLink) {
        if self.health.link != link {
            self.health.link = link;
            self.publish_health();
        }
    }

    fn publish_health(&mut self) {
        self.health.stamp = self.health_stamper.stamp();
        ipc::send(&self.health_port, self.health);
        self.last_health = Instant::now();
    }
}

/// Opens the port, retrying with a doubling backoff; keeps the heartbeat
/// and the health flowing meanwhile. `None` once shutdown was asked for.
fn open_with_backoff(
    config: &SensorConfig,
    ctx: &mut Context,
    ingest: &mut Ingest,
) -> Option<serialport::TTYPort> {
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
                sleep_looking_around(backoff, ctx, ingest);
                backoff = (backoff * 2).min(MAX_BACKOFF);
            }
        }
    }
    None
}

/// Sleeps `total`, in short steps that keep the heartbeat and the health going.
fn sleep_looking_around(total: Duration, ctx: &mut Context, ingest: &mut Ingest) {
    let until = Instant::now() + total;
    while Instant::now() < until && !ctx.shutdown.requested() {
        ctx.heartbeat.tick();
        ingest.housekeeping();
        std::thread::sleep(Duration::from_millis(10).min(total));
    }
}
