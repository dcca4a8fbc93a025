//! `detangle bench vision`: the curl ratio's sums timed on 640×480,
//! 1280×720 and 1920×1080 grey frames beside imageproc's straightforward
//! path and, when asked, beside OpenCV in the same run; then the camera's
//! own work on each 1080p frame at 30 frames/s.
//!
//! The machines this runs on are shared: a round times every size on
//! every path, one after the other, and the ratios of a round are what
//! compare; several rounds give their median and spread.

use std::path::Path;
use std::time::{Duration, Instant};

use detangle_camera::curl::{self, Kernel, gradient_sums, gradient_sums_baseline};
use detangle_camera::{Estimator, WigImage, grey, webcam};
use detangle_shared::config::CameraConfig;
use detangle_shared::messages::PixelRect;
use image::{DynamicImage, GrayImage};
use serde::Serialize;

use super::VisionError;
use super::opencv::OpenCv;
use crate::output;

/// The frame sizes timed: VGA, 720p and 1080p.
pub const SIZES: [(u32, u32); 3] = [(640, 480), (1280, 720), (1920, 1080)];

/// The largest difference from OpenCV's sums the bench accepts, as a
/// share: both take Rec. 709 grey and repeat the edge, so they should agree
/// exactly.
pub const OPENCV_SUMS_TOLERANCE: f64 = 0.0015;

/// Runs of detangle, then of OpenCV, in each of their turns.
pub const BATCH: usize = 50;

/// The frame rate the camera's own cost is measured at.
pub const CAMERA_FPS: f64 = 30.0;

/// Frames the camera's cost is measured over: two seconds at 30 frames/s.
pub const CAMERA_FRAMES: usize = 60;

/// What `detangle bench vision` is asked.
#[derive(Debug, Clone, Copy)]
pub struct Options<'a> {
    /// Runs of detangle (and OpenCV) per size and round; imageproc's far
    /// slower path runs a tenth as many, at least three.
    pub runs: usize,
    /// Rounds over every size.
    pub rounds: usize,
    /// The Python to run OpenCV in, when asked.
    pub opencv: Option<&'a Path>,
    /// Where to write the figures as JSON.
    pub out: Option<&'a Path>,
}

/// A median and a 99th percentile, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Times {
    /// Runs timed.
    pub runs: usize,
    /// Median, milliseconds.
    pub median_ms: f64,
    /// 99th percentile, milliseconds.
    pub p99_ms: f64,
    /// Mean, milliseconds.
    pub mean_ms: f64,
}

impl Times {
    fn of(mut times_ms: Vec<f64>) -> Times {
        times_ms.sort_by(f64::total_cmp);
        let at = |q: f64| times_ms[((times_ms.len() - 1) as f64 * q).round() as usize];
        Times {
            runs: times_ms.len(),
            median_ms: at(0.5),
            p99_ms: at(0.99),
            mean_ms: times_ms.iter().sum::<f64>() / times_ms.len() as f64,
        }
    }
}

/// One frame size in one round.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SizeTiming {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// detangle's sums.
    pub detangle: Times,
    /// imageproc's two Sobel images, then a sum over each.
    pub imageproc: Times,
    /// OpenCV's, when it ran.
    pub opencv: Option<Times>,
    /// imageproc's median over detangle's.
    pub over_imageproc: f64,
    /// OpenCV's median over detangle's: above 1, detangle is faster.
    pub over_opencv: Option<f64>,
}

/// Across the rounds, for one frame size: the median and the range.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spread {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// detangle's median time, `[median, min, max]` over the rounds, ms.
    pub detangle_ms: [f64; 3],
    /// OpenCV's, when it ran.
    pub opencv_ms: Option<[f64; 3]>,
    /// OpenCV's time over detangle's, each round's, `[median, min, max]`.
    pub over_opencv: Option<[f64; 3]>,
}

/// The camera's own work on each frame, paced at [`CAMERA_FPS`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraCost {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// Frames per second.
    pub fps: f64,
    /// Decoding the webcam's Motion-JPEG frame to RGB.
    pub decode: Times,
    /// RGB to Rec. 709 grey, as the webcam source does.
    pub grey: Times,
    /// The same grey by `image`'s `into_luma8`, the baseline of `grey`.
    pub grey_by_image: Times,
    /// The automatic crop.
    pub crop: Times,
    /// The sums and the ratio of the crop.
    pub sums: Times,
    /// Grey, crop and sums: measuring a frame the camera has.
    pub measure: Times,
    /// Measuring's mean time × the frame rate: the share of one core.
    pub measure_share_of_core: f64,
    /// The same with the decoding.
    pub with_decode_share_of_core: f64,
}

/// Everything the bench measured, for `--out`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Which kernel took detangle's sums.
    pub kernel: &'static str,
    /// OpenCV's version and threads, when it ran.
    pub opencv: Option<(String, u32)>,
    /// Why OpenCV did not run, when it was asked and could not.
    pub opencv_skipped: Option<String>,
    /// Each round's sizes.
    pub rounds: Vec<Vec<SizeTiming>>,
    /// Per size, over the rounds.
    pub spread: Vec<Spread>,
    /// The camera at 30 frames/s on 1080p.
    pub camera: CameraCost,
}

/// `detangle bench vision`: prints each round's table, the spread over the
/// rounds and the camera's cost, writes them to `options.out`, and fails
/// when detangle's sums differ from imageproc's or OpenCV's.
pub fn run(options: Options) -> Result<(), VisionError> {
    let kernel = Kernel::for_width(SIZES[0].0).name();
    let (mut opencv, opencv_skipped) = match options.opencv.map(OpenCv::start) {
        Some(Ok(peer)) => (Some(peer), None),
        Some(Err(why)) => (None, Some(why)),
        None => (None, None),
    };
    match (&opencv, &opencv_skipped) {
        (Some(peer), _) => println!(
            "detangle ({kernel}, one thread) beside OpenCV {} (Sobel into CV_16S, then cv2.norm L1; {} threads)",
            peer.version, peer.threads
        ),
        (None, Some(why)) => println!("OpenCV: skipped: {why}"),
        (None, None) => println!("OpenCV: not asked (--opencv [PYTHON] runs it beside detangle)"),
    }
    let peer = opencv.as_ref().map(|p| (p.version.clone(), p.threads));
    let mut rounds = vec![];
    for round in 1..=options.rounds {
        let timings = SIZES
            .iter()
            .map(|&size| time_size(size, options.runs, opencv.as_mut()))
            .collect::<Result<Vec<_>, _>>()?;
        print!("round {round} of {}\n{}", options.rounds, table(&timings));
        rounds.push(timings);
    }
    let spread = spread(&rounds);
    if options.rounds > 1 {
        print!("{}", spread_table(&spread));
    }
    drop(opencv);
    let camera = camera_cost(1920, 1080);
    print!("{}", camera_table(&camera));
    if let Some(path) = options.out {
        let report = Report {
            kernel,
            opencv: peer,
            opencv_skipped,
            rounds,
            spread,
            camera,
        };
        output::write_json(path, &report)?;
    }
    Ok(())
}

/// A synthetic wig of `width`×`height` in grey, as the camera sees it.
fn frame(width: u32, height: u32) -> GrayImage {
    WigImage {
        width,
        height,
        curl: 0.3,
        strands: width / 5,
        ..WigImage::default()
    }
    .render()
}

/// One size on every path; an error when a peer's sums differ.
fn time_size(
    (width, height): (u32, u32),
    runs: usize,
    opencv: Option<&mut OpenCv>,
) -> Result<SizeTiming, VisionError> {
    let image = frame(width, height);
    let whole = PixelRect {
        x: 0,
        y: 0,
        width,
        height,
    };
    let time = |runs: usize, f: &dyn Fn() -> (u64, u64)| -> Vec<f64> {
        (0..runs)
            .map(|_| timed(|| std::hint::black_box(f())).1)
            .collect()
    };
    let ours = gradient_sums(&image, whole);
    let theirs = gradient_sums_baseline(&image, whole);
    let differ = |peer, theirs| VisionError::SumsDiffer {
        width,
        height,
        peer,
        ours,
        theirs,
    };
    if ours != theirs {
        return Err(differ("imageproc", (theirs.0 as f64, theirs.1 as f64)));
    }
    // detangle and OpenCV take turns, a batch each, so that both see the
    // same machine: on a shared VM its speed swings within seconds.
    let (mut detangle, mut opencv_times) = (vec![], vec![]);
    let mut peer = opencv;
    for batch in (0..runs).step_by(BATCH) {
        let n = BATCH.min(runs - batch);
        detangle.extend(time(n, &|| {
            gradient_sums(std::hint::black_box(&image), whole)
        }));
        if let Some(peer) = peer.as_deref_mut() {
            let timing = peer.time(&image, n)?;
            let off = |ours: u64, theirs: f64| (ours as f64 - theirs).abs() / theirs.max(1.0);
            if off(ours.0, timing.sum_x).max(off(ours.1, timing.sum_y)) > OPENCV_SUMS_TOLERANCE {
                return Err(differ("OpenCV", (timing.sum_x, timing.sum_y)));
            }
            opencv_times.extend(timing.times_ms);
        }
    }
    let detangle = Times::of(detangle);
    let opencv = peer.map(|_| Times::of(opencv_times));
    let imageproc = Times::of(time((runs / 10).max(3), &|| {
        gradient_sums_baseline(std::hint::black_box(&image), whole)
    }));
    Ok(SizeTiming {
        width,
        height,
        detangle,
        imageproc,
        over_imageproc: imageproc.median_ms / detangle.median_ms,
        over_opencv: opencv.map(|o| o.median_ms / detangle.median_ms),
        opencv,
    })
}

/// `f`'s value and how long it took, milliseconds.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let start = Instant::now();
    let value = f();
    (value, start.elapsed().as_secs_f64() * 1e3)
}

/// One round's table.
pub fn table(timings: &[SizeTiming]) -> String {
    let mut out = format!(
        "{:<10} {:>5} {:>13} {:>8} {:>14} {:>11} {:>8} {:>11} {:>9}\n",
        "size",
        "runs",
        "detangle p50",
        "p99",
        "imageproc p50",
        "OpenCV p50",
        "p99",
        "x imageproc",
        "x OpenCV"
    );
    for t in timings {
        let opencv =
            |f: fn(&Times) -> f64| t.opencv.map_or("-".into(), |o| format!("{:.3}", f(&o)));
        out += &format!(
            "{:<10} {:>5} {:>13.3} {:>8.3} {:>14.3} {:>11} {:>8} {:>10.1}x {:>9}\n",
            format!("{}x{}", t.width, t.height),
            t.detangle.runs,
            t.detangle.median_ms,
            t.detangle.p99_ms,
            t.imageproc.median_ms,
            opencv(|o| o.median_ms),
            opencv(|o| o.p99_ms),
            t.over_imageproc,
            t.over_opencv.map_or("-".into(), |r| format!("{r:.2}x")),
        );
    }
    out
}

/// `[median, min, max]` of `values`.
fn median_range(mut values: Vec<f64>) -> [f64; 3] {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let median = if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    };
    [median, values[0], values[n - 1]]
}

/// Per size, the median and range over the rounds.
pub fn spread(rounds: &[Vec<SizeTiming>]) -> Vec<Spread> {
    (0..SIZES.len())
        .map(|i| {
            let of = |f: &dyn Fn(&SizeTiming) -> Option<f64>| {
                rounds
                    .iter()
                    .map(|round| f(&round[i]))
                    .collect::<Option<Vec<f64>>>()
                    .map(median_range)
            };
            Spread {
                width: rounds[0][i].width,
                height: rounds[0][i].height,
                detangle_ms: of(&|t| Some(t.detangle.median_ms))
                    .expect("every round times detangle"),
                opencv_ms: of(&|t| t.opencv.map(|o| o.median_ms)),
                over_opencv: of(&|t| t.over_opencv),
            }
        })
        .collect()
}

/// The spread's table.
pub fn spread_table(spread: &[Spread]) -> String {
    let range = |[median, low, high]: [f64; 3], digits: usize| {
        format!("{median:.digits$} ({low:.digits$}-{high:.digits$})")
    };
    let mut out = String::from("over the rounds: median (min-max)\n");
    out += &format!(
        "{:<10} {:>22} {:>22} {:>20}\n",
        "size", "detangle p50, ms", "OpenCV p50, ms", "x OpenCV"
    );
    for s in spread {
        out += &format!(
            "{:<10} {:>22} {:>22} {:>20}\n",
            format!("{}x{}", s.width, s.height),
            range(s.detangle_ms, 3),
            s.opencv_ms.map_or("-".into(), |r| range(r, 3)),
            s.over_opencv.map_or("-".into(), |r| range(r, 2)),
        );
    }
    out
}

/// The camera's work on a `width`×`height` wig, frame by frame at
/// [`CAMERA_FPS`] for [`CAMERA_FRAMES`] frames, with the default
/// configuration (automatic crop, stored calibration): the pauses between
/// frames let caches and the core go cold, as they do in the camera.
pub fn camera_cost(width: u32, height: u32) -> CameraCost {
    let rgb = WigImage {
        width,
        height,
        curl: 0.3,
        strands: width / 5,
        coverage: (0.7, 0.85),
        ..WigImage::default()
    }
    .render_rgb();
    let mut jpeg = std::io::Cursor::new(vec![]);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode_image(&rgb)
        .expect("a synthetic frame encodes");
    let jpeg = jpeg.into_inner();
    let estimator = Estimator::new(&CameraConfig::default());
    let period = Duration::from_secs_f64(1.0 / CAMERA_FPS);
    let mut stages: [Vec<f64>; 6] = Default::default();
    let mut next = Instant::now();
    for frame in 0..CAMERA_FRAMES {
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        next += period;
        let (decoded, decode) =
            timed(|| webcam::decode_mjpeg(&jpeg, width, height).expect("the frame decodes"));
        // The baseline and detangle's grey take turns at going first, so
        // that neither always finds the frame in the cache.
        let copy = DynamicImage::ImageRgb8(decoded.clone());
        let ((grey_image, grey), baseline) = if frame % 2 == 0 {
            let baseline = timed(|| std::hint::black_box(copy.into_luma8())).1;
            (timed(|| grey::rec709(&decoded)), baseline)
        } else {
            let ours = timed(|| grey::rec709(&decoded));
            (ours, timed(|| std::hint::black_box(copy.into_luma8())).1)
        };
        let (found, crop) = timed(|| estimator.crop(&grey_image).expect("the wig is found"));
        let sums = timed(|| {
            std::hint::black_box(curl::measure(&grey_image, found).expect("the wig is measured"))
        })
        .1;
        for (stage, time) in
            stages
                .iter_mut()
                .zip([decode, baseline, grey, crop, sums, grey + crop + sums])
        {
            stage.push(time);
        }
    }
    let [decode, grey_by_image, grey, crop, sums, measure] = stages.map(Times::of);
    CameraCost {
        width,
        height,
        fps: CAMERA_FPS,
        measure_share_of_core: measure.mean_ms * CAMERA_FPS / 1e3,
        with_decode_share_of_core: (measure.mean_ms + decode.mean_ms) * CAMERA_FPS / 1e3,
        decode,
        grey,
        grey_by_image,
        crop,
        sums,
        measure,
    }
}

/// The camera's cost as a person reads it.
pub fn camera_table(cost: &CameraCost) -> String {
    let mut out = format!(
        "the camera on a {}x{} wig at {} frames/s, {} frames, milliseconds\n{:<24} {:>8} {:>8} {:>8}\n",
        cost.width, cost.height, cost.fps, CAMERA_FRAMES, "stage", "p50", "p99", "mean"
    );
    for (stage, times) in [
        ("decode Motion-JPEG", cost.decode),
        ("grey (Rec. 709)", cost.grey),
        ("  the same by image", cost.grey_by_image),
        ("automatic crop", cost.crop),
        ("sums and ratio", cost.sums),
        ("measuring: all but decode", cost.measure),
    ] {
        out += &format!(
            "{stage:<24} {:>8.3} {:>8.3} {:>8.3}\n",
            times.median_ms, times.p99_ms, times.mean_ms
        );
    }
    out += &format!(
        "measuring takes {:.1} % of one core at {} frames/s ({:.1} % with the decoding)\n",
        cost.measure_share_of_core * 100.0,
        cost.fps,
        cost.with_decode_share_of_core * 100.0
    );
    out
}
