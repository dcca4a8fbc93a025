//! `detangle-rig`: the simulated rig that stands in for the hardware in the
//! demo and the tests. It presents a load cell and a GRBL 1.1 arm
//! controller on pseudo-terminals, linked at the configured device paths,
//! so the real sensor and arm-bridge services run against it unchanged; a
//! simulated hair turns the arm's motion into the load cell's force. Tests
//! and benchmarks inject faults on the load-cell line by publishing a
//! `RigCommand` on `ipc::RIG_COMMAND`.

pub mod arm;
pub mod brush;
pub mod error;
pub mod firmware;
pub mod franky;
pub mod gcode;
pub mod grbl;
pub mod hair;
pub mod homing;
pub mod hook;
pub mod loadcell;
pub mod motion;
pub mod noise;
pub mod pty;
pub mod record;
pub mod settings;
pub mod sim;
pub mod status;

use std::error::Error;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::time::{Duration, Instant};

use detangle_shared::Config;
use detangle_shared::clock::now_ns;
use detangle_shared::config::RigArm;
use detangle_shared::ipc;
use detangle_shared::messages::RigCommand;
use detangle_shared::process::Context;

use crate::arm::{Arm, Relay};
use crate::error::RigError;
use crate::firmware::Firmware;
use crate::franky::FrankySim;
use crate::grbl::Grbl;
use crate::loadcell::Fault;
use crate::pty::{ExclusiveWatch, Link, Pty};
use crate::record::Recorder;
use crate::settings::Settings;

/// How often the main thread checks for shutdown and fault commands and
/// sends its heartbeat.
const MAIN_PERIOD: Duration = Duration::from_millis(10);
/// How often the terminals are checked for an exclusive flag left by a dead client.
const RECLAIM_PERIOD: Duration = Duration::from_millis(250);

/// Runs the rig until shutdown: checks the rig's own rules
/// ([`Config::check_rig`]: a robot's configuration need not follow them),
/// opens the two terminals, links them at `sensor.port` and `arm.port`,
/// starts the real-time loop, hands it every fault commanded on
/// `ipc::RIG_COMMAND`, and sends the heartbeat (which tells the demo the
/// devices are ready). The links are removed on the way out, whatever the
/// outcome.
pub fn run(ctx: &mut Context) -> Result<(), Box<dyn Error>> {
    let config = ctx.config.clone();
    config.check_rig()?;
    // Listening before the devices appear, so no command sent once they
    // exist is missed.
    let commands = ipc::subscriber(&ctx.node, &ipc::RIG_COMMAND)?;
    // Set up before the arm's port appears, so no client sees a board
    // that is still starting.
    let controller = controller(&config)?;
    let loadcell = Pty::open("sensor.port")?;
    let arm = Pty::open("arm.port")?;
    let _loadcell_link = Link::create("sensor.port", &config.sensor.port, loadcell.path())?;
    let _arm_link = Link::create("arm.port", &config.arm.port, arm.path())?;
    tracing::info!(
        loadcell = %loadcell.path().display(),
        link = %config.sensor.port,
        unit = ?config.sensor.unit,
        rate_hz = config.sensor.rate_hz,
        "load cell ready"
    );
    tracing::info!(arm = %arm.path().display(), link = %config.arm.port, "arm ready");
    {
        let mut stdout = std::io::stdout().lock();
        writeln!(
            stdout,
            "loadcell {} -> {}",
            loadcell.path().display(),
            config.sensor.port
        )?;
        writeln!(
            stdout,
            "arm {} -> {}",
            arm.path().display(),
            config.arm.port
        )?;
        stdout.flush()?;
    }
    let recorder = match config.rig.record.as_str() {
        "" => None,
        path => Some(Recorder::create(path, now_ns())?),
    };

    let mut watches = [loadcell.exclusive_watch()?, arm.exclusive_watch()?];
    let stop = Arc::new(AtomicBool::new(false));
    let (faults, fault_receiver) = std::sync::mpsc::channel();
    let (watch_sender, replugged) = std::sync::mpsc::channel();
    let channels = sim::Channels {
        faults: fault_receiver,
        watches: watch_sender,
        stop: stop.clone(),
    };
    let sim = sim::spawn(&config, controller, loadcell, arm, recorder, channels)?;
    let mut last_reclaim = Instant::now();
    while !ctx.shutdown.requested() && !sim.is_finished() {
        ctx.heartbeat.tick();
        ipc::drain(&commands, |command| forward(command, &faults));
        // After an unplug the load cell is a new terminal.
        while let Ok(watch) = replugged.try_recv() {
            watches[0] = watch;
        }
        if last_reclaim.elapsed() >= RECLAIM_PERIOD {
            last_reclaim = Instant::now();
            reclaim(&watches);
        }
        std::thread::sleep(MAIN_PERIOD);
    }
    stop.store(true, Ordering::Relaxed);
    // The loop returns early only with an error; after a stop it returns Ok.
    match sim.join() {
        Ok(result) => Ok(result?),
        Err(_) => Err(RigError::LoopPanicked.into()),
    }
}

/// The arm's controller `rig.arm` names. The firmware is built if need be,
/// started in a directory of its own, and set up as an operator sets up a
/// board: the rig's feed, acceleration and travel on every axis
/// (`$110`–`$132`), as the model has them, and with `rig.homing` hard
/// limits and homing on (`$21=1`, `$22=1`, `$23=7`) and the board
/// power-cycled, so that it comes up in Alarm; the rest keeps the
/// firmware's defaults.
fn controller(config: &Config) -> Result<Arm, RigError> {
    let rig = &config.rig;
    match rig.arm {
        RigArm::Model => Ok(Arm::Model(Grbl::new(Settings::new(rig)))),
        RigArm::Grbl11h => {
            let exe = firmware::build().map_err(Box::new)?;
            let dir = std::env::temp_dir().join(format!("detangle-grbl-{}", std::process::id()));
            let travel = Settings::new(rig).travel_mm();
            let mut settings = Vec::new();
            for (axis, travel_mm) in (0..3).zip(travel) {
                settings.push((110 + axis, rig.max_feed_mm_per_min));
                settings.push((120 + axis, rig.accel_mm_per_s2));
                settings.push((130 + axis, travel_mm));
            }
            if rig.homing {
                settings.extend([(21, 1.0), (22, 1.0), (23, 7.0)]);
            }
            let mut firmware = Firmware::start(&exe, &dir, &settings).map_err(Box::new)?;
            if rig.homing {
                // Homing takes effect at power-up, which comes up in Alarm.
                firmware.power_cycle().map_err(Box::new)?;
            }
            tracing::info!(exe = %exe.display(), dir = %dir.display(), "GRBL 1.1h firmware ready");
            Ok(Arm::Firmware(Relay::new(firmware)))
        }
        RigArm::FrankySim => Ok(Arm::FrankySim(FrankySim::start(config)?)),
    }
}

/// Hands a commanded fault to the real-time loop.
fn forward(command: &RigCommand, faults: &Sender<Fault>) {
    let fault = Fault::from(command);
    tracing::info!(%fault, sequence = command.stamp.sequence, "fault commanded");
    // Fails only once the loop has ended, and then the rig is stopping.
    let _ = faults.send(fault);
}

/// Clears exclusive-open flags left on the terminals by clients that died.
fn reclaim(watches: &[ExclusiveWatch]) {
    for watch in watches {
        match watch.release_abandoned_exclusive() {
            Ok(true) => tracing::info!(
                key = watch.key(),
                "cleared exclusive mode left by a client that died"
            ),
            Ok(false) => {}
            Err(e) => tracing::warn!(key = watch.key(), error = %e, "cannot check exclusive mode"),
        }
    }
}
