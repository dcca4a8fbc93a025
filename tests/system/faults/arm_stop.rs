//! The arm bridge's own stop path under faults of its own:
//! a stderr that blocks every log write, a stop thread that stops
//! responding, and a board whose planner is bigger than GRBL's 16 blocks.
//! Each on the rig's model of GRBL, judged from the bridge's stop reports
//! and the rig's record.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::AsFd;
use std::process::Stdio;
use std::time::{Duration, Instant};

use detangle::launch::System;
use detangle_shared::config::MIN_RELEASE_DWELL_MS;
use detangle_shared::ipc;
use detangle_shared::messages::{ClearRequest, StopReport};
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::sys::ptrace;
use nix::sys::wait::{WaitPidFlag, WaitStatus, waitpid};
use nix::unistd::Pid;

use super::*;

/// The processes of the stop path; the arm bridge is started by each test.
const BEFORE_THE_ARM: [Role; 3] = [Role::Rig, Role::Sensor, Role::Watchdog];
/// STOPs made while the bridge's stderr blocks.
const STOPS: usize = 20;
/// Longest wait for anything the test waits on: a guard against hangs only.
const GUARD: Duration = Duration::from_secs(10);

/// The stop path on its own instance in `dir`, everything but the arm
/// bridge running; the shortest release dwell, so that STOPs follow each
/// other quickly.
fn stop_path(name: &str) -> (System, Config, std::path::PathBuf) {
    let dir = run_dir(name);
    let mut config = util::config(name, &dir);
    config.watchdog.release_dwell_ms = MIN_RELEASE_DWELL_MS;
    let system = System::start_some(config.clone(), &bin_dir(), &dir, &BEFORE_THE_ARM).unwrap();
    (system, config, dir)
}

/// Fills the pipe whose write end is `writer` until a write would block,
/// and leaves it blocking: whoever writes to it next waits for a reader.
fn fill(writer: &File) {
    let fd = writer.as_fd();
    let flags = OFlag::from_bits_truncate(fcntl(fd, FcntlArg::F_GETFL).unwrap());
    fcntl(fd, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK)).unwrap();
    let chunk = [b'#'; 4096];
    let mut filled = 0;
    loop {
        match (&*writer).write(&chunk) {
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
            Err(e) => panic!("filling the pipe: {e}"),
        }
    }
    fcntl(fd, FcntlArg::F_SETFL(flags)).unwrap();
    assert!(filled > 0);
}

/// Asks the watchdog to clear (as the controller) until its state says it has.
fn clear(
    clears: &iceoryx2::port::publisher::Publisher<ipc::Service, ClearRequest, ()>,
    safety: &iceoryx2::port::subscriber::Subscriber<
        ipc::Service,
        detangle_shared::messages::SafetyState,
        (),
    >,
    stamper: &mut Stamper,
) {
    let deadline = Instant::now() + GUARD;
    let mut asked = Instant::now() - Duration::from_secs(1);
    loop {
        let mut released = false;
        ipc::drain(safety, |s| released = !s.latched);
        if released {
            return;
        }
        assert!(Instant::now() < deadline, "the watchdog never cleared");
        if asked.elapsed() > Duration::from_millis(20) {
            let request = ClearRequest {
                stamp: stamper.stamp(),
                requester: Role::Controller,
                withdraw: false,
            };
            ipc::send(clears, request);
            asked = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_bridge_whose_log_writes_block_still_writes_every_stop_byte() {
    let _turn = util::one_at_a_time();
    let (mut system, config, dir) = stop_path("arm-stderr-blocked");
    // The bridge's stderr is a pipe nobody reads.
    let (mut reader, writer) = io::pipe().unwrap();
    let writer = File::from(std::os::fd::OwnedFd::from(writer));
    let filler = writer.try_clone().unwrap();
    system
        .spawn_logging_to(Role::Arm, &bin_dir(), Stdio::from(writer))
        .unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    let node = system.node();
    let rig = ipc::publisher(node, &ipc::RIG_COMMAND).unwrap();
    let clears = ipc::publisher(node, &ipc::CLEAR_REQUEST).unwrap();
    let safety = ipc::subscriber(node, &ipc::SAFETY).unwrap();
    let reports = ipc::subscriber(node, &ipc::STOP_REPORT).unwrap();
    let (mut clear_stamper, mut rig_stamper) = (Stamper::default(), Stamper::default());
    clear(&clears, &safety, &mut clear_stamper);
    // From here every log write of the bridge's would wait for a reader.
    fill(&filler);

    let mut stops: Vec<StopReport> = vec![];
    for n in 1..=STOPS {
        clear(&clears, &safety, &mut clear_stamper);
        ipc::drain(&reports, |_| {});
        let spiked = now_ns();
        let spike = rig_command(
            &mut rig_stamper,
            LineFault::Spike,
            2.0 * config.session.pain_threshold_n,
            0,
        );
        ipc::send(&rig, spike);
        let deadline = Instant::now() + GUARD;
        let report = loop {
            let mut found = None;
            ipc::drain(&reports, |r| {
                if r.cause == StopCause::ForceThreshold && r.latched_ns >= spiked {
                    found = found.or(Some(*r));
                }
            });
            if let Some(report) = found {
                break report;
            }
            assert!(
                Instant::now() < deadline,
                "STOP {n} of {STOPS}: no stop byte from the bridge with its stderr blocked; logs in {}",
                dir.display()
            );
            std::thread::sleep(Duration::from_micros(200));
        };
        stops.push(report);
    }
    // The watchdog's latched state (its stamp) → the stop byte written, as
    // the bridge reports it: the wake-up and the write.
    let mut after_latch_us: Vec<f64> = stops
        .iter()
        .map(|r| r.written_ns.saturating_sub(r.latched_ns) as f64 / 1e3)
        .collect();
    after_latch_us.sort_by(f64::total_cmp);
    let median = after_latch_us[after_latch_us.len() / 2];
    let max = *after_latch_us.last().unwrap();
    eprintln!(
        "stderr blocked: {STOPS} stop bytes, latched state -> stop byte p50 {median:.0} us, max {max:.0} us"
    );
    assert!(
        median < 5_000.0,
        "the stop byte is written within 5 ms of the latched state: {after_latch_us:?}"
    );
    // A reader at last: the lines the bridge queued meanwhile come out.
    let fd = reader.as_fd();
    let flags = OFlag::from_bits_truncate(fcntl(fd, FcntlArg::F_GETFL).unwrap());
    fcntl(fd, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK)).unwrap();
    let mut text = String::new();
    let took = Instant::now();
    let mut buf = [0u8; 65536];
    let written = |text: &str| text.matches("STOP written to the arm").count();
    while took.elapsed() < GUARD && written(&text) < STOPS {
        match reader.read(&mut buf) {
            Ok(n) => text.push_str(&String::from_utf8_lossy(&buf[..n])),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5))
            }
            Err(e) => panic!("reading the bridge's stderr: {e}"),
        }
    }
    drop((rig, clears, safety, reports));
    let leftovers = system.shutdown();
    assert!(
        written(&text) >= STOPS,
        "the bridge's log of its stops, queued while stderr blocked: {}",
        &text[text.len().saturating_sub(2000)..]
    );
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let rows = read_record(std::path::Path::new(&config.rig.record));
    let bytes = rows
        .iter()
        .filter(|r| r.event == "rt" && r.detail == "!")
        .count();
    assert!(
        bytes >= STOPS,
        "{bytes} stop bytes reached the rig, {STOPS} STOPs"
    );
}

/// The id of the thread named `name` in process `pid`.
fn thread_named(pid: u32, name: &str) -> Pid {
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let task = task.unwrap().path();
        let comm = std::fs::read_to_string(task.join("comm")).unwrap_or_default();
        if comm.trim() == name {
            let tid: i32 = task.file_name().unwrap().to_str().unwrap().parse().unwrap();
            return Pid::from_raw(tid);
        }
    }
    panic!("process {pid} has no thread named {name}");
}

/// A thread this test traces. Let go on drop, even when the test fails:
/// a process whose traced thread was never let go or reaped cannot be
/// reaped itself.
struct Traced(Pid);

impl Drop for Traced {
    fn drop(&mut self) {
        let _ = ptrace::detach(self.0, None);
        let _ = waitpid(self.0, Some(WaitPidFlag::WNOHANG | WaitPidFlag::__WALL));
    }
}

#[test]
fn a_stop_thread_that_stops_responding_makes_the_bridge_stop_the_arm_and_exit() {
    let _turn = util::one_at_a_time();
    let (mut system, config, dir) = stop_path("arm-stop-thread-hung");
    system.spawn(Role::Arm, &bin_dir()).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    let pid = system.pid(Role::Arm).unwrap();
    // Only the stop thread stops (a SIGSTOP would stop the whole process):
    // ptrace stops one thread, as a thread parked in the kernel would be.
    let tid = thread_named(pid, "arm-stop");
    ptrace::seize(tid, ptrace::Options::empty()).unwrap();
    let traced = Traced(tid);
    let hung_at = now_ns();
    ptrace::interrupt(tid).unwrap();
    let deadline = Instant::now() + GUARD;
    let mut exited = false;
    while !exited {
        assert!(
            Instant::now() < deadline,
            "the bridge went on without its stop thread; logs in {}",
            dir.display()
        );
        // The traced thread's end is reported here, and reaped, before the
        // process's own end can be.
        match waitpid(tid, Some(WaitPidFlag::WNOHANG | WaitPidFlag::__WALL)) {
            Ok(WaitStatus::Exited(..) | WaitStatus::Signaled(..)) | Err(_) => exited = true,
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    drop(traced);
    let leftovers = system.shutdown();
    assert!(
        leftovers.failed.iter().any(|(role, _)| *role == Role::Arm),
        "the bridge exits with an error: {leftovers:?}"
    );
    let log = std::fs::read_to_string(dir.join("arm.log")).unwrap();
    assert!(
        log.contains("the stop thread made no pass"),
        "the bridge says why it exits: {log}"
    );
    // Twice the watchdog's timeout, never under 100 ms (the stop thread's StopSettings::stall_ns).
    let stall_ms = (2.0 * config.arm.watchdog_timeout_ms).max(100.0);
    let rows = read_record(std::path::Path::new(&config.rig.record));
    let stop = rows
        .iter()
        .find(|r| r.event == "rt" && r.detail == "!" && r.t_ns > hung_at)
        .unwrap_or_else(|| panic!("no stop byte reached the rig after the stop thread hung"));
    let after_ms = (stop.t_ns - hung_at) as f64 / 1e6;
    eprintln!("stop thread hung: stop byte {after_ms:.1} ms after (stall bound {stall_ms} ms)");
    assert!(
        after_ms < stall_ms + MARGIN_MS,
        "{after_ms} ms: the stall bound is {stall_ms} ms plus the {MARGIN_MS} ms margin"
    );
}

#[test]
fn a_board_with_a_bigger_planner_never_holds_more_than_two_jogs() {
    let _turn = util::one_at_a_time();
    let name = "arm-planner-35";
    let dir = run_dir(name);
    let mut config = util::config(name, &dir);
    // Grbl-Mega's build: a 36-block planner, `Bf:35` at rest.
    config.rig.planner_blocks = 35;
    let mut system = System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Rig]).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    // Its reports with MPos and Bf, as the docs recommend.
    crate::check::set(&config.arm.port, &["$10=3"]);
    for role in Role::ALL.into_iter().filter(|&r| r != Role::Rig) {
        system.spawn(role, &bin_dir()).unwrap();
    }
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    system
        .start_session(
            &Start::default(),
            Duration::from_secs(60),
            &util::shutdown(),
        )
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    let reports = system
        .reports_until_the_end(&util::shutdown(), |_| {})
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    let leftovers = system.shutdown();
    assert_eq!(
        reports.last().map(|r| r.outcome),
        Some(SessionOutcome::Finished),
        "{reports:#?}"
    );
    assert!(leftovers.is_clean(), "{leftovers:?}");
    let rows = read_record(std::path::Path::new(&config.rig.record));
    let held: Vec<usize> = rows
        .iter()
        .filter(|r| r.event == "planner")
        .map(|r| r.detail.parse().unwrap())
        .collect();
    let most = held.iter().copied().max().unwrap_or(0);
    eprintln!(
        "planner of 35: {} jogs planned, at most {most} blocks held",
        held.len()
    );
    assert!(held.len() > 10, "the session jogged: {held:?}");
    assert!(most <= 2, "the planner held {most} blocks: {held:?}");
    let log = std::fs::read_to_string(dir.join("arm.log")).unwrap();
    assert!(
        log.contains("planner_blocks_free_when_empty=Some(35)"),
        "the bridge read the planner's size"
    );
}
