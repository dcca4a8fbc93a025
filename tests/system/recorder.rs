//! System tests of the session recorder: the real recorder process writes
//! what the real rig and sensor publish while the test says, as the
//! controller does, that a session runs; its file opens with any MCAP
//! reader, closed cleanly or killed with SIGKILL.

use std::path::{Path, PathBuf};
use std::time::Duration;

use detangle::launch::System;
use detangle::report;
use detangle_shared::Config;
use detangle_shared::ipc::{self, Service};
use detangle_shared::messages::{Role, SessionPhase, SessionState};
use iceoryx2::port::publisher::Publisher;

use detangle_testkit::wait_until;

use crate::util::{self, bin_dir, run_dir};

/// What the test says of the session, in the controller's place.
type Sessions = Publisher<Service, SessionState, ()>;

/// Starts the recorder, the rig and the sensor in a run directory of
/// `name`, waits until they are ready, and says that session 7 runs.
fn start_recording(name: &str) -> (System, Config, PathBuf, Sessions) {
    let dir = run_dir(name);
    let config = util::config(name, &dir);
    let roles = [Role::Recorder, Role::Rig, Role::Sensor];
    let mut system = System::start_some(config.clone(), &bin_dir(), &dir, &roles).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    let sessions = ipc::publisher(system.node(), &ipc::SESSION).unwrap();
    ipc::send(&sessions, util::session_state(7, SessionPhase::Running, 1));
    (system, config, dir, sessions)
}

/// Records for `seconds`, then ends the recorder with `stop`; returns the
/// recording.
fn record(name: &str, seconds: f64, stop: impl FnOnce(&mut System)) -> (PathBuf, PathBuf) {
    let _turn = util::one_at_a_time();
    let (mut system, config, dir, sessions) = start_recording(name);
    std::thread::sleep(Duration::from_secs_f64(seconds));
    stop(&mut system);
    drop(sessions);
    let leftovers = system.shutdown();
    assert!(leftovers.shm_files.is_empty(), "{leftovers:?}");
    let files: Vec<PathBuf> = std::fs::read_dir(&config.recorder.dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    (files[0].clone(), dir)
}

/// Every message has its schema embedded and decodes by it: JSON with a
/// JSON Schema, or one of Foxglove's well-known types in protobuf.
fn assert_self_describing(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    let mut json = 0;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let Ok(message) = message else { break };
        let schema = message.channel.schema.as_ref().expect("a schema");
        match message.channel.message_encoding.as_str() {
            "json" => {
                assert_eq!(schema.encoding, "jsonschema");
                serde_json::from_slice::<serde_json::Value>(&message.data).unwrap();
                json += 1;
            }
            "protobuf" => {
                assert_eq!(schema.encoding, "protobuf");
                util::decode_well_known(&schema.name, &message.data);
            }
            other => panic!("{}: a message encoded as {other}", message.channel.topic),
        }
    }
    assert!(json > 0);
    // The rig and the sensor alone: the watchdog's and the arm's lines
    // are not there, but the file still has its Foxglove channels.
    let summary = mcap::Summary::read(&bytes).ok().flatten();
    if let Some(summary) = summary {
        let topics: Vec<&str> = summary
            .channels
            .values()
            .map(|c| c.topic.as_str())
            .collect();
        for topic in [
            detangle_view::CAMERA,
            detangle_view::BRUSH,
            detangle_view::LOG,
        ] {
            assert!(topics.contains(&topic), "no channel {topic} in {topics:?}");
        }
    }
}

#[test]
fn a_cleanly_stopped_recording_is_complete_and_describes_itself() {
    let (path, dir) = record("rec-clean", 1.0, |_| {});
    let bytes = std::fs::read(&path).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "no summary");
    assert_self_describing(&path);
    let session = report::read(&path).unwrap();
    assert!(session.cut_short.is_none(), "{:?}", session.cut_short);
    assert!(
        session.forces.len() > 500,
        "{} samples",
        session.forces.len()
    );
    let config = session.config.expect("the configuration is in the file");
    assert_eq!(config.sensor.rate_hz, 1000.0);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_recording_killed_with_sigkill_reads_up_to_its_last_chunk() {
    let (path, dir) = record("rec-kill", 2.0, |system| system.crash(Role::Recorder));
    let bytes = std::fs::read(&path).unwrap();
    // No summary, no footer: the recorder never finished the file.
    assert!(mcap::Summary::read(&bytes).map_or(true, |s| s.is_none()));
    assert_self_describing(&path);
    let session = report::read(&path).unwrap();
    // Chunks are written out every 500 ms: of 2 s of 1 kHz samples, at
    // least the first second's are in completed chunks.
    assert!(
        session.forces.len() > 1000,
        "{} samples",
        session.forces.len()
    );
    let times: Vec<u64> = session.forces.iter().map(|f| f.0).collect();
    assert!(
        times.windows(2).all(|w| w[0] <= w[1]),
        "samples out of order"
    );
    // And the report is still drawn, saying the file ended early and how
    // much of it could be read.
    let note = report::summary_lines(&session, 10.0).join("\n");
    assert!(
        note.contains(&format!(
            "the file ends early (its recorder was stopped hard): read {} messages over the first ",
            session.messages
        )),
        "{note}"
    );
    let out = dir.join("report");
    let pngs = report::write(&session, &out).unwrap();
    assert_eq!(pngs.len(), 3);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_restarted_recorder_repairs_the_file_its_killed_predecessor_cut() {
    let _turn = util::one_at_a_time();
    let (mut system, config, dir, sessions) = start_recording("rec-repair");
    std::thread::sleep(Duration::from_secs(2));
    system.crash(Role::Recorder);
    let recordings = Path::new(&config.recorder.dir);
    let files = |dir: &Path| -> Vec<PathBuf> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        files
    };
    let cut_path = files(recordings).pop().expect("the cut recording");
    let cut = std::fs::read(&cut_path).unwrap();
    assert!(mcap::Summary::read(&cut).map_or(true, |s| s.is_none()));
    let streamed = mcap::MessageStream::new(&cut)
        .unwrap()
        .take_while(Result::is_ok)
        .count() as u64;
    assert!(streamed > 1000, "{streamed} messages before the cut");

    system.spawn(Role::Recorder, &bin_dir()).unwrap();
    let mut sequence = 1;
    let repaired = wait_until(Duration::from_secs(30), || {
        // The session goes on, and the controller says so once a second:
        // the new recorder takes it up in a file of its own.
        sequence += 1;
        ipc::send(
            &sessions,
            util::session_state(7, SessionPhase::Running, sequence),
        );
        std::fs::read(&cut_path)
            .ok()
            .and_then(|bytes| mcap::Summary::read(&bytes).ok().flatten())
            .is_some()
    });
    for _ in 0..10 {
        sequence += 1;
        ipc::send(
            &sessions,
            util::session_state(7, SessionPhase::Running, sequence),
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = std::fs::read_to_string(system.log_path(Role::Recorder)).unwrap();
    assert!(repaired, "not repaired; the recorder's log:\n{log}");
    let bytes = std::fs::read(&cut_path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, streamed);
    assert!(!summary.chunk_indexes.is_empty());
    assert_eq!(summary.metadata_indexes.len(), 1, "the configuration");
    assert!(mcap::MessageStream::new(&bytes).unwrap().all(|m| m.is_ok()));
    assert!(
        log.contains("cut recording repaired") && log.contains(&format!("messages={streamed}")),
        "{log}"
    );
    assert_self_describing(&cut_path);
    let session = report::read(&cut_path).unwrap();
    assert!(session.cut_short.is_none(), "{:?}", session.cut_short);
    drop(sessions);
    let leftovers = system.shutdown();
    assert!(leftovers.shm_files.is_empty(), "{leftovers:?}");
    // The old file, repaired, and the new recorder's own, closed cleanly.
    let after = files(recordings);
    assert_eq!(after.len(), 2, "{after:?}");
    for file in &after {
        let bytes = std::fs::read(file).unwrap();
        assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "{file:?}");
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn each_session_has_a_file_of_its_own_named_by_its_id_and_nothing_is_recorded_between() {
    let _turn = util::one_at_a_time();
    let (system, config, dir, sessions) = start_recording("rec-sessions");
    std::thread::sleep(Duration::from_secs(1));
    ipc::send(&sessions, util::session_state(7, SessionPhase::Idle, 2));
    // Between sessions: a second of samples that no file may hold.
    std::thread::sleep(Duration::from_secs(1));
    let between = util::now_ns();
    std::thread::sleep(Duration::from_millis(200));
    ipc::send(&sessions, util::session_state(8, SessionPhase::Running, 3));
    std::thread::sleep(Duration::from_secs(1));
    ipc::send(&sessions, util::session_state(8, SessionPhase::Idle, 4));
    std::thread::sleep(Duration::from_millis(500));
    drop(sessions);
    let leftovers = system.shutdown();
    assert!(leftovers.shm_files.is_empty(), "{leftovers:?}");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&config.recorder.dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    for (name, id) in names.iter().zip([7, 8]) {
        let prefix = format!("session-{id}-");
        let utc = name
            .strip_prefix(&prefix)
            .and_then(|rest| rest.strip_suffix(".mcap"))
            .unwrap_or_else(|| panic!("{name} is not {prefix}<UTC>.mcap"));
        assert!(
            utc.len() == 16 && utc.as_bytes()[8] == b'T' && utc.ends_with('Z'),
            "{name}"
        );
    }
    for (file, closed) in files.iter().zip([between, util::now_ns()]) {
        let bytes = std::fs::read(file).unwrap();
        assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "{file:?}");
        let recorded = report::read(file).unwrap();
        assert!(
            recorded.forces.len() > 500,
            "{file:?}: {}",
            recorded.forces.len()
        );
        let last = recorded.forces.iter().map(|f| f.0).max().unwrap();
        assert!(
            last < closed,
            "{file:?} holds samples after its session ended"
        );
    }
    let second = report::read(&files[1]).unwrap();
    let first = second.forces.iter().map(|f| f.0).min().unwrap();
    assert!(
        first >= between,
        "the second file holds samples from between the sessions"
    );
    let _ = std::fs::remove_dir_all(dir);
}
