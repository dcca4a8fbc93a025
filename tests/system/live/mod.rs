//! System test of the live view: a WebSocket client, speaking the Foxglove
//! WebSocket protocol from its specification (not the SDK's own client),
//! connects to the real `detangle-live` during a real session, and the
//! recorder's file of the same session is compared with what it was
//! served; every JSON channel of both is read with the viewers' own code.

mod client;
mod shutdown;
mod ws_protocol;

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use detangle_shared::ipc;
use detangle_shared::messages::{ClearRequest, ForceSample, Role};
use futures_util::SinkExt;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::{Bytes, Message};

use crate::util::{self, Harness, bin_dir};
use client::{Served, expected, judged, read_for};

#[test]
fn a_foxglove_client_sees_the_session_as_the_bus_and_the_recording_carry_it() {
    let _turn = util::one_at_a_time();
    let dir = util::run_dir("live");
    let port = util::free_port();
    let config = judged(util::config("live", &dir), port);
    let recordings = config.recorder.dir.clone();
    let mut h = Harness::start(config.clone(), &dir);
    h.system.spawn(Role::Live, &bin_dir()).unwrap();
    let clears = ipc::subscriber(h.system.node(), &ipc::CLEAR_REQUEST).unwrap();

    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let served = runtime.block_on(async {
        let mut socket = client::connect(port, &dir).await;
        let mut served = Served::default();
        let every_topic = expected();
        read_for(&mut socket, &mut served, &mut || h.seen.pump(), Duration::from_secs(20), &|s| {
            every_topic.keys().all(|t| s.channels.values().any(|c| &c.topic == t))
        })
        .await;

        // Subscribe to everything, as the app's layout would.
        client::subscribe_all(&mut socket, &served).await;
        // Until a stroke report, a camera frame, a log line and plenty of force came.
        read_for(&mut socket, &mut served, &mut || h.seen.pump(), Duration::from_secs(90), &|s| {
            s.on(ipc::FORCE.name).len() > 2000
                && !s.on(detangle_view::CAMERA).is_empty()
                && !s.on(ipc::STROKE_REPORT.name).is_empty()
                && !s.on(detangle_view::LOG).is_empty()
                && !s.on(detangle_view::BRUSH).is_empty()
        })
        .await;

        // A client that tries to publish a clear request is refused.
        socket
            .send(Message::text(
                json!({ "op": "advertise", "channels": [{
                    "id": 7, "topic": ipc::CLEAR_REQUEST.name, "encoding": "json",
                    "schemaName": "ClearRequest", "schema": "{}", "schemaEncoding": "jsonschema"
                }]})
                .to_string(),
            ))
            .await
            .unwrap();
        let mut attempt = vec![1u8];
        attempt.extend_from_slice(&7u32.to_le_bytes());
        attempt.extend_from_slice(
            br#"{"stamp":{"sequence":424242,"timestamp_ns":1},"requester":"Controller","withdraw":false}"#,
        );
        socket
            .send(Message::Binary(Bytes::from(attempt)))
            .await
            .unwrap();
        read_for(&mut socket, &mut served, &mut || h.seen.pump(), Duration::from_secs(2), &|s| {
            !s.statuses.is_empty()
        })
        .await;
        served
    });

    // The server says who it is, and offers nothing a client could act on.
    let info = served.info.as_ref().expect("no serverInfo");
    assert_eq!(info["name"], detangle_live::SERVER_NAME);
    assert_eq!(
        info["capabilities"].as_array().map(Vec::len),
        Some(0),
        "{info}"
    );
    assert_eq!(
        info["metadata"]["instance"],
        config.ipc.prefix.as_str(),
        "{info}"
    );
    // Every channel, with its schema.
    let described = served.described();
    assert_eq!(described, expected());

    // Force: value for value what an iceoryx2 subscriber of the same test got.
    let on_bus: BTreeMap<u64, ForceSample> = h
        .seen
        .forces
        .iter()
        .map(|f| (f.stamp.sequence, *f))
        .collect();
    let served_forces: Vec<Value> = served
        .on(ipc::FORCE.name)
        .iter()
        .map(|d| serde_json::from_slice(d).unwrap())
        .collect();
    let mut last_sequence = None;
    for value in &served_forces {
        let sequence = value["stamp"]["sequence"].as_u64().unwrap();
        let bus = on_bus
            .get(&sequence)
            .unwrap_or_else(|| panic!("served sample {sequence} never was on the bus"));
        assert_eq!(value["force_n"].as_f64().unwrap(), bus.force_n);
        assert_eq!(
            value["stamp"]["timestamp_ns"].as_u64().unwrap(),
            bus.stamp.timestamp_ns
        );
        if let Some(last) = last_sequence {
            assert_eq!(sequence, last + 1, "a served sample was skipped");
        }
        last_sequence = Some(sequence);
    }

    // The camera's frame decodes as an image of the size the camera measured.
    use foxglove::Decode;
    let frame =
        foxglove::messages::CompressedImage::decode(served.on(detangle_view::CAMERA)[0].as_slice())
            .unwrap();
    assert_eq!(frame.format, "png");
    let image = image::load_from_memory(&frame.data).unwrap();
    let curl: Value =
        serde_json::from_slice(served.on(ipc::CURL.name).last().expect("a curl estimate")).unwrap();
    assert_eq!(
        (image.width(), image.height()),
        (
            curl["image_width"].as_u64().unwrap() as u32,
            curl["image_height"].as_u64().unwrap() as u32
        )
    );
    // Each copy of a frame (the newest goes out again every 2 s) carries
    // the time the camera took it, and is sent after it.
    let camera = served.channel(detangle_view::CAMERA);
    let mut stamps: BTreeMap<Vec<u8>, BTreeSet<(u32, u32)>> = BTreeMap::new();
    for (data, log_time) in served.data[&camera].iter().zip(&served.log_times[&camera]) {
        let copy = foxglove::messages::CompressedImage::decode(data.as_slice()).unwrap();
        let stamp = copy.timestamp.unwrap();
        let taken_ns = u64::from(stamp.sec()) * 1_000_000_000 + u64::from(stamp.nsec());
        assert!(taken_ns <= *log_time, "a frame sent before it was taken");
        stamps
            .entry(copy.data.to_vec())
            .or_default()
            .insert((stamp.sec(), stamp.nsec()));
    }
    assert!(
        stamps.values().all(|s| s.len() == 1),
        "a frame's copies differ in time: {:?}",
        stamps.values()
    );
    for data in served.on(detangle_view::BRUSH) {
        util::decode_well_known("foxglove.FrameTransform", data);
    }

    // The publish attempt was answered with an error, and never reached the bus.
    assert!(
        served
            .statuses
            .iter()
            .any(|s| s["level"] == 2 && s["message"].as_str().unwrap().contains("clientPublish")),
        "{:?}",
        served.statuses
    );
    let mut forged = vec![];
    ipc::drain(&clears, |c: &ClearRequest| forged.push(c.stamp.sequence));
    assert!(
        !forged.contains(&424242),
        "a client's clear request reached the bus"
    );

    drop(clears);
    let (_, leftovers) = h.shutdown();
    assert!(
        leftovers.is_clean(),
        "{leftovers:?}; logs in {}",
        dir.display()
    );

    // The recording of the same session has the same channels, described alike.
    let file = std::fs::read_dir(&recordings)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("a recording");
    let bytes = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let recorded: BTreeMap<String, (String, String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().unwrap();
            (
                c.topic.clone(),
                (
                    c.message_encoding.clone(),
                    schema.name.clone(),
                    schema.encoding.clone(),
                ),
            )
        })
        .collect();
    let live_topics: BTreeSet<_> = described.keys().collect();
    let recorded_topics: BTreeSet<_> = recorded.keys().collect();
    assert_eq!(recorded_topics, live_topics);
    assert_eq!(recorded, described);

    // Foxglove's and Lichtblick's reader takes every JSON channel, served
    // and recorded, and every message validates against its schema.
    let mut channels = served.json_channels();
    channels.extend(client::recorded_json_channels(&bytes));
    assert_eq!(
        channels.len(),
        2 * 14,
        "every JSON channel, live and recorded"
    );
    let account = client::read_as_the_viewers_do(&channels, &dir);
    eprintln!("{account}");

    // The layout in deploy/foxglove shows only what is served.
    let layout = include_str!("../../../deploy/foxglove/detangle-layout.json");
    for topic in util::layout_topics(layout) {
        assert!(
            described.contains_key(&topic),
            "the layout shows {topic}, which nobody serves"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
