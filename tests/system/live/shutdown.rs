//! The live view as a session ends and everything stops: a client that
//! watched a session gets all of it, its last stroke among it, before the
//! server closes the connection.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use detangle::operate::Start;
use detangle_shared::ipc;
use detangle_shared::messages::Role;
use foxglove::Decode;

use super::client::{self, Served, judged, read_for};
use crate::util::{self, Harness, bin_dir};

/// Strokes per session: short sessions, five in a row.
const STROKES: u32 = 3;

/// Watches the live view on `port` from a thread of its own, as a viewer
/// would: subscribes to every channel, says so on `subscribed`, then reads
/// until the server closes the connection.
fn watch(port: u16, dir: PathBuf, subscribed: mpsc::Sender<()>) -> Served {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let mut socket = client::connect(port, &dir).await;
        let mut served = Served::default();
        let every_topic = client::expected();
        read_for(
            &mut socket,
            &mut served,
            &mut || {},
            Duration::from_secs(20),
            &|s| {
                every_topic
                    .keys()
                    .all(|t| s.channels.values().any(|c| &c.topic == t))
            },
        )
        .await;
        client::subscribe_all(&mut socket, &served).await;
        subscribed.send(()).unwrap();
        // Until the server closes; the deadline only guards a hang.
        read_for(
            &mut socket,
            &mut served,
            &mut || {},
            Duration::from_secs(600),
            &|s| s.closed.is_some(),
        )
        .await;
        served
    })
}

/// One session watched from before its start to the live view's close;
/// what the bus carried and what the client was served must agree.
fn one_session(run: u32) {
    let dir = util::run_dir(&format!("live-end-{run}"));
    let port = util::free_port();
    let mut config = judged(util::config("liveend", &dir), port);
    config.session.max_strokes = STROKES;
    // A client's queue that never overflows: this test judges the end of
    // the session, not a client left behind.
    config.live.client_backlog = 65_536;
    let mut h = Harness::start_idle(config, &dir);
    h.system.spawn(Role::Live, &bin_dir()).unwrap();
    let (subscribed, ready) = mpsc::channel();
    let watcher = std::thread::spawn({
        let dir = dir.clone();
        move || watch(port, dir, subscribed)
    });
    ready
        .recv_timeout(Duration::from_secs(60))
        .unwrap_or_else(|e| {
            panic!(
                "run {run}: no client subscribed ({e}); logs in {}",
                dir.display()
            )
        });
    h.start_session(&Start::default());
    h.wait_for_end(Duration::from_secs(300)).unwrap();
    let (seen, leftovers) = h.shutdown();
    assert!(
        leftovers.is_clean(),
        "{leftovers:?}; logs in {}",
        dir.display()
    );
    let served = watcher.join().unwrap();

    // Every stroke report, the session's last among them.
    let reports: Vec<u64> = served
        .json_on(ipc::STROKE_REPORT.name)
        .iter()
        .map(|r| r["stroke"].as_u64().unwrap())
        .collect();
    let on_bus: Vec<u64> = seen.reports.iter().map(|r| u64::from(r.stroke)).collect();
    assert!(
        !on_bus.is_empty(),
        "run {run}: no stroke; logs in {}",
        dir.display()
    );
    assert_eq!(
        reports, on_bus,
        "run {run}: stroke reports served and on the bus"
    );
    // The log line of each.
    let lines: Vec<String> = served
        .on(detangle_view::LOG)
        .iter()
        .map(|d| {
            foxglove::messages::Log::decode(d.as_slice())
                .unwrap()
                .message
        })
        .collect();
    for stroke in &on_bus {
        let line = format!("stroke {stroke} (");
        assert!(
            lines.iter().any(|l| l.starts_with(&line)),
            "run {run}: no log line for stroke {stroke}: {lines:#?}"
        );
    }
    // Every force sample of the session up to its last report, but those
    // the live view itself says the bus overwrote before it could read
    // them (it runs on idle CPU time only), and the last one among them.
    let end = seen.reports.last().unwrap().stamp.timestamp_ns;
    let served_forces: BTreeSet<u64> = served
        .json_on(ipc::FORCE.name)
        .iter()
        .map(|f| f["stamp"]["sequence"].as_u64().unwrap())
        .collect();
    let first = *served_forces.first().expect("force samples");
    let session: Vec<u64> = seen
        .forces
        .iter()
        .filter(|f| f.stamp.sequence >= first && f.stamp.timestamp_ns <= end)
        .map(|f| f.stamp.sequence)
        .collect();
    let missed: Vec<u64> = session
        .iter()
        .copied()
        .filter(|s| !served_forces.contains(s))
        .collect();
    let overwritten = overwritten(&dir.join("live.log"));
    assert!(
        missed.len() as u64 <= overwritten && !missed.contains(session.last().unwrap()),
        "run {run}: {} force samples of the session never reached the client \
         ({overwritten} overwritten on the bus), {:?} to {:?}, the session's last \
         being {:?}; logs in {}",
        missed.len(),
        missed.first(),
        missed.last(),
        session.last(),
        dir.display()
    );
    eprintln!(
        "run {run}: {} strokes, {} force samples served, close {:?}",
        on_bus.len(),
        served_forces.len(),
        served.closed
    );
    remove(&dir);
}

/// The force samples the live view's log says the bus overwrote before it
/// read them.
fn overwritten(log: &Path) -> u64 {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    text.lines()
        .filter_map(|l| l.split("since_start=").nth(1))
        .filter_map(|n| n.split_whitespace().next()?.parse().ok())
        .max()
        .unwrap_or(0)
}

fn remove(dir: &Path) {
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_client_gets_every_stroke_of_five_sessions_in_a_row_before_the_live_view_closes() {
    let _turn = util::one_at_a_time();
    for run in 1..=5 {
        one_session(run);
    }
}
