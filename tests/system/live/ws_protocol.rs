//! The live view as Foxglove's own client library sees it:
//! `@foxglove/ws-protocol` 0.8.0, the newest on npm, from Node. On the
//! library's own subprotocol it is refused; on the SDK's it is served; and
//! what it sees when it closes, and when the server closes, is what
//! docs/live.md says.

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use detangle_shared::messages::Role;
use serde_json::{Value, json};

use super::client::{self, judged};
use crate::peers;
use crate::util::{self, Harness, bin_dir};

#[test]
fn foxglove_s_client_library_is_refused_on_its_subprotocol_and_served_on_the_sdk_s() {
    let _turn = util::one_at_a_time();
    let dir = util::run_dir("live-library");
    let port = util::free_port();
    let config = judged(util::config("livelib", &dir), port);
    let mut h = Harness::start_idle(config, &dir);
    h.system.spawn(Role::Live, &bin_dir()).unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            Instant::now() < deadline,
            "the live view never listened; logs in {}",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    let mut node = peers::spawn_node(
        "ws_protocol.js",
        &json!({ "url": format!("ws://127.0.0.1:{port}") }),
        &dir,
    );
    let (lines, findings) = mpsc::channel();
    let stdout = node.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let _ = lines.send(serde_json::from_str::<Value>(&line.unwrap()).unwrap());
        }
    });
    let mut said = vec![];
    // Until the second client is subscribed; the deadline only guards a hang.
    while !said.iter().any(|f: &Value| f["ready"] == true) {
        match findings.recv_timeout(Duration::from_secs(60)) {
            Ok(finding) => said.push(finding),
            Err(e) => panic!(
                "ws_protocol.js stopped ({e}) after {said:#?}: {:?}",
                node.wait_with_output()
            ),
        }
    }
    // The server stops under the second client.
    let (_, leftovers) = h.shutdown();
    assert!(leftovers.is_clean(), "{leftovers:?}");
    said.extend(findings.iter());
    let out = node.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{said:#?}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    eprintln!("{said:#?}");
    // Offering only `foxglove.websocket.v1`, the library's own name, is
    // refused with the SDK's misleading words.
    assert_eq!(
        said[0],
        json!({ "offered": "foxglove.websocket.v1", "status": 400,
                "body": "Missing expected sec-websocket-protocol header" })
    );
    // On `foxglove.sdk.v1` the same library is served everything.
    assert_eq!(said[1]["serverInfo"], detangle_live::SERVER_NAME);
    assert!(said[1]["messages"].as_u64() >= Some(10), "{said:#?}");
    let topics: Vec<&str> = said[1]["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    for topic in client::expected().keys() {
        assert!(
            topics.contains(&topic.as_str()),
            "{topic} not advertised: {topics:?}"
        );
    }
    // A client's close frame is not answered, and the server's close
    // carries no code (docs/live.md).
    assert_eq!(
        said[2],
        json!({ "closedBy": "client", "code": 1006, "wasClean": false })
    );
    assert_eq!(
        said[4],
        json!({ "closedBy": "server", "code": 1005, "wasClean": true })
    );
    let _ = std::fs::remove_dir_all(&dir);
}
