//! `detangle bench vision` beside OpenCV, a peer from PyPI in a virtual
//! environment: both take the same frames in the same run and must give
//! the same sums; without a Python that has cv2 the comparison is skipped,
//! saying why, and the rest still runs.

use std::process::Command;

use serde_json::Value;

use crate::peers;
use crate::util::{self, run_dir, said};

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_detangle"))
        .args(["bench", "vision", "--runs", "5"])
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn bench_vision_times_opencv_beside_detangle_on_the_same_frames_with_the_same_sums() {
    let python = peers::opencv_python();
    let _turn = util::one_at_a_time();
    let dir = run_dir("vision-bench-opencv");
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("vision.json");
    let out = bench(&[
        "--rounds",
        "2",
        "--opencv",
        python.to_str().unwrap(),
        "--out",
        json.to_str().unwrap(),
    ]);
    let text = said(&out);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("beside OpenCV 5.1.0 (Sobel into CV_16S"),
        "{text}"
    );
    assert!(text.contains("over the rounds: median (min-max)"), "{text}");
    assert!(text.contains("% of one core at 30 frames/s"), "{text}");
    let report: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(report["opencv"][0], "5.1.0", "{report}");
    let rounds = report["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    for size in rounds.iter().flat_map(|r| r.as_array().unwrap()) {
        let ratio = size["over_opencv"].as_f64().unwrap();
        let times = |path: &str| size[path]["median_ms"].as_f64().unwrap();
        assert!(
            (ratio - times("opencv") / times("detangle")).abs() < 1e-9,
            "{size}"
        );
        assert_eq!(size["opencv"]["runs"], 5, "{size}");
    }
    for spread in report["spread"].as_array().unwrap() {
        let [median, low, high] = [0, 1, 2].map(|i| spread["over_opencv"][i].as_f64().unwrap());
        assert!(low <= median && median <= high, "{spread}");
    }
    let share = report["camera"]["measure_share_of_core"].as_f64().unwrap();
    let mean = report["camera"]["measure"]["mean_ms"].as_f64().unwrap();
    assert!((share - mean * 30.0 / 1e3).abs() < 1e-9, "{report}");
}

#[test]
fn bench_vision_skips_opencv_saying_why_when_python_or_cv2_is_missing() {
    let _turn = util::one_at_a_time();
    let dir = run_dir("vision-bench-no-opencv");
    std::fs::create_dir_all(&dir).unwrap();
    // A Python without site-packages: no cv2 whatever is installed.
    let bare = dir.join("python-without-site-packages");
    std::fs::write(&bare, "#!/bin/sh\nexec python3 -S \"$@\"\n").unwrap();
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&bare, std::fs::Permissions::from_mode(0o755)).unwrap();
    for (python, why) in [
        (
            bare.to_str().unwrap(),
            format!(
                "OpenCV: skipped: {} has no OpenCV (ModuleNotFoundError: No module named 'cv2')",
                bare.display()
            ),
        ),
        (
            "/nonexistent/python3",
            "OpenCV: skipped: cannot run /nonexistent/python3: No such file or directory".into(),
        ),
    ] {
        let out = bench(&["--opencv", python]);
        let text = said(&out);
        assert!(out.status.success(), "{text}");
        assert!(text.contains(&why), "{text}");
        let row = text.lines().find(|l| l.starts_with("1920x1080")).unwrap();
        assert!(row.ends_with(" -"), "no ratio to OpenCV: {row}");
    }
}
