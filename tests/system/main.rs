//! The system tests: the real processes, real shared memory and real
//! pseudo-terminals, with the simulated rig (or the real GRBL firmware) at
//! the hardware's boundary. One binary, as ripgrep keeps its own: the
//! harness builds once, each module uses the part of it it needs, and the
//! tests take turns on the machine ([`util::one_at_a_time`]).

// The harness: the processes, an observer of their messages, the rig's record.
mod util;

// GRBL's alarm lock at connect (on the firmware) and homing and a hard limit (on the model).
mod alarm;
// The camera replaying a directory of wig images.
mod camera;
// The command line's refusals: flags out of range, errors' form.
mod cli;
// `detangle check` on the rig's devices, the real firmware, misconfigured
// versions of each, and the running services.
mod check;
// Deployment: systemd notifications, install and uninstall, permissions.
mod deploy;
// Processes killed or frozen while a session runs, and the load-cell faults.
mod faults;
// A Franka FR3 in franky-sim: a session, the stops, the reflex, the second force source.
mod franka;
// The live view, as a Foxglove client sees it, beside the recording.
mod live;
// The peers' own code: the viewers' from npm, OpenCV from PyPI (franky-sim's venv is the rig's).
mod peers;
// The operator's commands on a running robot: session start and stop,
// the emergency stop and the clear, on the real firmware.
mod operate;
// The operator's commands on files: `curl` on wigs of known curl, and
// every command given a file of the wrong kind.
mod operator;
// The session recorder, stopped cleanly or killed.
mod recorder;
// The load-cell line in each format, its bad inputs, replug and calibration.
mod sensor;
// Whole sessions, on the rig's GRBL model and on the real firmware.
mod session;
// `detangle status` against a session, no instance, and another user.
mod status;
// `bench vision` beside OpenCV.
mod vision;
