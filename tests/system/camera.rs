//! System tests of the camera: the real camera process replays a directory
//! of synthetic wig images of known curl, the real recorder keeps each
//! estimate and the very frame it came from.

use std::time::Duration;

use detangle::launch::System;
use detangle::vision;
use detangle_shared::config::FrameSourceKind;
use detangle_shared::ipc;
use detangle_shared::messages::{Role, SessionPhase};

use crate::util::{self, bin_dir, run_dir};

#[test]
fn a_replayed_directory_gives_each_images_curl_in_order_and_the_recording_keeps_every_frame() {
    let _turn = util::one_at_a_time();
    let name = "camera-dir";
    let dir = run_dir(name);
    let images = dir.join("images");
    // Three wigs of R/P 0.2, 0.5 and 0.8 (other seeds than the calibration's).
    let mut cases: Vec<_> = vision::eval_set(3, 320, 240)
        .into_iter()
        .filter(|c| c.lighting.name() == "studio" && c.colour.name() == "brown")
        .collect();
    for (wig, curl) in cases.iter_mut().zip([0.2, 0.5, 0.8]) {
        wig.curl = curl;
        wig.seed += 500;
    }
    vision::write_set(&cases, &images).unwrap();
    let mut config = util::config(name, &dir);
    config.camera.source = FrameSourceKind::Directory;
    config.camera.path = images.display().to_string();
    config.camera.period_s = 0.3;
    // The recorder first, so that it sees every frame from the first.
    let mut system =
        System::start_some(config.clone(), &bin_dir(), &dir, &[Role::Recorder]).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    // A session runs, as the controller would say: the recorder records it.
    let sessions = ipc::publisher(system.node(), &ipc::SESSION).unwrap();
    ipc::send(&sessions, util::session_state(1, SessionPhase::Running, 1));
    system.spawn(Role::Camera, &bin_dir()).unwrap();
    system
        .wait_ready(Duration::from_secs(60), &util::shutdown())
        .unwrap_or_else(|e| panic!("{e}; logs in {}", dir.display()));
    std::thread::sleep(Duration::from_secs(3));
    drop(sessions);
    let leftovers = system.shutdown();
    assert!(leftovers.shm_files.is_empty(), "{leftovers:?}");

    let recording = std::fs::read_dir(&config.recorder.dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .next()
        .expect("a recording");
    let bytes = std::fs::read(&recording).unwrap();
    // Every estimate, in order, without the republished repeats.
    let mut curls: Vec<f64> = vec![];
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic == "detangle/v1/curl" {
            let json: serde_json::Value = serde_json::from_slice(&message.data).unwrap();
            let curl = json["curl_ratio"].as_f64().unwrap();
            if curls.last() != Some(&curl) {
                curls.push(curl);
            }
        }
    }
    assert_eq!(curls.len(), 3, "{curls:?}; logs in {}", dir.display());
    for (got, want) in curls.iter().zip([0.2, 0.5, 0.8]) {
        assert!(
            (got - want).abs() < 0.08,
            "R/P {want}: estimated {got} ({curls:?})"
        );
    }
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let frames: Vec<_> = summary
        .attachment_indexes
        .iter()
        .map(|index| mcap::read::attachment(&bytes, index).unwrap())
        .filter(|a| a.name.starts_with("curl-frame"))
        .collect();
    assert_eq!(
        frames.len(),
        3,
        "{:?}",
        frames.iter().map(|a| &a.name).collect::<Vec<_>>()
    );
    for (attachment, curl) in frames.iter().zip(&curls) {
        assert!(
            attachment.name.contains(&format!("curl={curl:.3}")),
            "{}",
            attachment.name
        );
        let frame = image::load_from_memory(&attachment.data).unwrap();
        assert_eq!((frame.width(), frame.height()), (320, 240));
    }
    let _ = std::fs::remove_dir_all(dir);
}
