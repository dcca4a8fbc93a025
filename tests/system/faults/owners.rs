//! Who may speak on the stop path: only the watchdog
//! publishes the safety state and rings the stop event, and only the
//! controller publishes leases, motions and tares, so a second publisher, from
//! any process of the services' user, is refused; and viewers, however
//! many run at once, never take the ports a restarted watchdog or arm
//! bridge needs, nor keep the operator's emergency stop off the bus.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use detangle_shared::ipc;
use detangle_shared::messages::{Role, StopCause};

use crate::util::{self, Harness, bin_dir, now_ns, run_dir, said};

/// Runs the `detangle` binary with `args` on `dir`'s instance.
fn detangle(dir: &std::path::Path, args: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_detangle"));
    command
        .args(args)
        .arg("--config")
        .arg(dir.join("detangle.toml"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    command
}

#[test]
fn a_second_publisher_of_the_safety_state_the_stop_event_the_lease_or_the_motions_is_refused() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("owners");
    let h = Harness::start_idle(util::config("owners", &dir), &dir);
    let node = h.system.node();
    let refusals = [
        ("safety", ipc::publisher(node, &ipc::SAFETY).err()),
        ("lease", ipc::publisher(node, &ipc::LEASE).err()),
        ("motions", ipc::publisher(node, &ipc::STROKE_COMMAND).err()),
        ("tares", ipc::publisher(node, &ipc::TARE_REQUEST).err()),
    ];
    for (what, refusal) in refusals {
        let refusal =
            refusal.unwrap_or_else(|| panic!("a second publisher of the {what} was let in"));
        assert!(
            refusal
                .to_string()
                .contains("only one process may publish there"),
            "{what}: {refusal}"
        );
    }
    assert!(
        ipc::notifier(node, &ipc::STOP_EVENT).is_err(),
        "a second notifier of the stop event was let in"
    );
    // The requests stay open to the operator's commands and the services.
    assert!(ipc::publisher(node, &ipc::CLEAR_REQUEST).is_ok());
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
}

#[test]
fn viewers_filling_every_seat_keep_neither_a_restarted_watchdog_and_bridge_nor_a_stop_off_the_bus()
{
    let _turn = util::one_at_a_time();
    let dir = run_dir("seats");
    let mut h = Harness::start_idle(util::config("seats", &dir), &dir);
    // Every viewer's seat taken by a `detangle status` listening for 10 s.
    let mut viewers: Vec<Child> = (0..ipc::VIEWER_SEATS)
        .map(|_| {
            detangle(&dir, &["status", "--window-ms", "10000"])
                .spawn()
                .unwrap()
        })
        .collect();
    let full = Instant::now() + Duration::from_secs(8);
    let refused = loop {
        let one_more = detangle(&dir, &["status", "--window-ms", "120"])
            .output()
            .unwrap();
        let text = said(&one_more);
        if text.contains(ipc::VIEWER_SEAT.name) || Instant::now() > full {
            break text;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        refused.contains(&format!("all {} seats", ipc::VIEWER_SEATS)),
        "one viewer more than the seats was not refused: {refused}"
    );

    // A crash of the watchdog and of the arm bridge, and their restart.
    let restarted = now_ns();
    for role in [Role::Watchdog, Role::Arm] {
        h.system.crash(role);
        h.system.spawn(role, &bin_dir()).unwrap();
    }
    let (watchdog, arm) = (
        h.system.pid(Role::Watchdog).unwrap(),
        h.system.pid(Role::Arm).unwrap(),
    );
    assert!(
        h.pump_until(Duration::from_secs(5), |seen| {
            seen.heard_from(Role::Watchdog, watchdog)
                && seen.heard_from(Role::Arm, arm)
                && seen.safety.iter().any(|s| s.stamp.timestamp_ns > restarted)
        }),
        "the restarted watchdog and arm bridge did not rejoin; logs in {}",
        dir.display()
    );

    // The operator's stop still gets through, to the restarted watchdog.
    let asked = now_ns();
    let stop = detangle(&dir, &["stop"]).output().unwrap();
    assert_eq!(stop.status.code(), Some(0), "{}", said(&stop));
    assert!(
        h.pump_until(Duration::from_secs(3), |seen| {
            seen.safety.iter().any(|s| {
                s.latched && s.cause == StopCause::OperatorStop && s.stamp.timestamp_ns > asked
            })
        }),
        "the restarted watchdog did not latch the operator's stop; logs in {}",
        dir.display()
    );
    // Both still run a second later: neither gave up for want of a port.
    h.pump_for(Duration::from_secs(1));
    let lately = now_ns() - 500_000_000;
    for (role, pid) in [(Role::Watchdog, watchdog), (Role::Arm, arm)] {
        assert!(
            h.seen
                .heartbeats
                .iter()
                .any(|b| b.role == role && b.pid == pid && b.stamp.timestamp_ns > lately),
            "the restarted {} stopped; logs in {}",
            role.name(),
            dir.display()
        );
    }
    for viewer in &mut viewers {
        let _ = viewer.kill();
        let _ = viewer.wait();
    }
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
}
