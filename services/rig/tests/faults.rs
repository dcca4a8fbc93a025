//! The rig as it runs: `detangle_rig::run` with its own node, faults
//! commanded over iceoryx2 on `ipc::RIG_COMMAND`, and clients on the load
//! cell's and the arm's terminals, as the sensor and the arm bridge would be.

use std::fs::OpenOptions;
use std::io::{Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use detangle_rig::loadcell::BANNER;
use detangle_shared::Config;
use detangle_shared::ipc;
use detangle_shared::messages::{BadInput, LineFault, RigCommand, Role, Stamper};
use detangle_testkit::{Instance, ServiceThread, wait_until};

const TIMEOUT: Duration = Duration::from_secs(10);

/// Whole lines from the load cell (LF or CRLF), each with when it was read,
/// through a port opened as the sensor opens it.
struct Lines {
    port: serialport::TTYPort,
    partial: String,
}

impl Lines {
    /// Opens the load cell at `path` and reads what a board that resets on
    /// open sends first: the tail of the line the open cut into, the start
    /// of the line the reset cut off running into the banner's first line,
    /// and the banner's second.
    fn open(path: &Path) -> Lines {
        let port = serialport::new(path.to_str().unwrap(), 115_200)
            .timeout(Duration::from_millis(20))
            .open_native()
            .unwrap();
        let mut cell = Lines {
            port,
            partial: String::new(),
        };
        let boot: Vec<String> = (0..3).map(|_| cell.next().0).collect();
        assert!(
            boot[1].ends_with(BANNER[0]) && boot[2] == BANNER[1],
            "{boot:?}"
        );
        cell
    }

    fn next(&mut self) -> (String, Instant) {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            if let Some(end) = self.partial.find('\n') {
                let line = self.partial[..end].trim_end_matches('\r').to_string();
                self.partial.drain(..=end);
                return (line, Instant::now());
            }
            assert!(
                Instant::now() < deadline,
                "no line; partial {:?}",
                self.partial
            );
            let mut buf = [0u8; 512];
            match self.port.read(&mut buf) {
                Ok(n) => self.partial.push_str(&String::from_utf8_lossy(&buf[..n])),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => panic!("reading the load cell: {e}"),
            }
        }
    }
}

fn wait_for(path: &Path) {
    assert!(
        wait_until(TIMEOUT, || path.exists()),
        "{} never appeared",
        path.display()
    );
}

/// The `t_ns` of every record row of `event` whose detail is `detail`.
fn rows(record: &str, event: &str, detail: &str) -> Vec<u64> {
    record
        .lines()
        .filter_map(|row| {
            let fields: Vec<&str> = row.split(',').collect();
            (fields[1] == event && fields[4] == detail).then(|| fields[0].parse().unwrap())
        })
        .collect()
}

#[test]
fn commanded_faults_reach_the_load_cell_line_and_the_record() {
    let dir = std::env::temp_dir().join(format!("detangle-rig-faults-{}", std::process::id()));
    let instance = Instance::new("rigflt");
    let mut config = Config {
        ipc: instance.ipc().clone(),
        ..Config::default()
    };
    config.sensor.port = dir.join("loadcell").display().to_string();
    config.arm.port = dir.join("arm").display().to_string();
    config.rig.record = dir.join("record.csv").display().to_string();
    // A creeping zero, measured from the first readings to the last.
    config.rig.drift_n_per_s = 0.1;
    config.validate().unwrap();

    // The rig, on its own thread as its own process would run it.
    let rig = ServiceThread::spawn(Role::Rig, config.clone(), detangle_rig::run);
    wait_for(Path::new(&config.sensor.port));
    wait_for(Path::new(&config.arm.port));
    let mut cell = Lines::open(Path::new(&config.sensor.port));
    let mut arm = OpenOptions::new()
        .read(true)
        .write(true)
        .open(&config.arm.port)
        .unwrap();
    let first: Vec<(f64, Instant)> = (0..50)
        .map(|_| {
            let (line, at) = cell.next();
            (line.parse().unwrap(), at)
        })
        .collect();

    let node = ipc::node(&config.ipc, "rig-test").unwrap();
    let commands = ipc::publisher(&node, &ipc::RIG_COMMAND).unwrap();
    let mut stamper = Stamper::default();
    let mut command = |fault, force_n, duration_ms| {
        let command = RigCommand {
            stamp: stamper.stamp(),
            fault,
            force_n,
            duration_ms,
            bad_input: BadInput::Empty,
            wig: 0,
        };
        // Delivered to one subscriber: the rig, listening since it started.
        assert_eq!(commands.send_copy(command).unwrap(), 1);
    };

    // A spike: one line of 25 N among the readings; the "arm bridge"
    // answers it with a jog cancel, as it would after a STOP.
    command(LineFault::Spike, 25.0, 0);
    let mut after = vec![];
    loop {
        let (line, _) = cell.next();
        if line == "25.0000" {
            arm.write_all(&[0x85]).unwrap();
            break;
        }
        after.push(line);
    }
    for _ in 0..50 {
        after.push(cell.next().0);
    }
    for line in &after {
        let force: f64 = line.parse().unwrap_or_else(|_| panic!("{line:?}"));
        assert!(force.abs() < 0.5, "{line:?} besides the one spike");
    }

    // Stuck for 100 ms: about 100 samples, the line before and its repeats
    // identical; no live cell repeats itself that long.
    command(LineFault::Stuck, 0.0, 100);
    let lines: Vec<String> = (0..400).map(|_| cell.next().0).collect();
    let longest_run = lines
        .chunk_by(|a, b| a == b)
        .map(|run| run.len())
        .max()
        .unwrap();
    assert!((95..=102).contains(&longest_run), "{longest_run}");

    // Silent for 100 ms: the line pauses, and no sample comes late.
    command(LineFault::Silence, 0.0, 100);
    let mut previous = cell.next().1;
    let mut longest_pause = Duration::ZERO;
    for _ in 0..300 {
        let (_, at) = cell.next();
        longest_pause = longest_pause.max(at - previous);
        previous = at;
    }
    assert!(
        longest_pause >= Duration::from_millis(50),
        "{longest_pause:?}"
    );

    // Garbage for 50 ms: about 50 lines no parser takes, then readings again.
    command(LineFault::Garbage, 0.0, 50);
    let lines: Vec<String> = (0..300).map(|_| cell.next().0).collect();
    let junk = lines.iter().filter(|l| l.parse::<f64>().is_err()).count();
    assert!((45..=52).contains(&junk), "{junk} junk lines");
    assert!(
        lines[lines.len() - 100..]
            .iter()
            .all(|l| l.parse::<f64>().is_ok())
    );

    // Unplugged for 200 ms: the line hangs up, then a new terminal appears
    // at the same path and readings flow from it.
    let old_terminal = std::fs::read_link(&config.sensor.port).unwrap();
    command(LineFault::Unplug, 0.0, 200);
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let mut buf = [0u8; 512];
        match cell.port.read(&mut buf) {
            Ok(0) => break,
            Err(e) if e.kind() != std::io::ErrorKind::TimedOut => break,
            Ok(_) | Err(_) => assert!(Instant::now() < deadline, "the line never hung up"),
        }
    }
    let new_terminal = loop {
        match std::fs::read_link(&config.sensor.port) {
            Ok(target) if target != old_terminal => break target,
            _ => {
                assert!(Instant::now() < deadline, "no new terminal at the path");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    };
    let mut cell = Lines::open(&new_terminal);
    let last: Vec<(f64, Instant)> = (0..50)
        .map(|_| {
            let (line, at) = cell.next();
            let force = line
                .parse()
                .unwrap_or_else(|_| panic!("{line:?} after the replug"));
            (force, at)
        })
        .collect();
    let mean = |readings: &[(f64, Instant)]| readings.iter().map(|r| r.0).sum::<f64>() / 50.0;
    let elapsed = last[25].1 - first[25].1;
    let crept = mean(&last) - mean(&first);
    let expected = config.rig.drift_n_per_s * elapsed.as_secs_f64();
    assert!(
        (crept - expected).abs() < 0.03,
        "crept {crept} N, expected {expected} N"
    );

    // A snag of 6 N, armed while the brush is clear of the hair: it catches
    // where the arm comes to rest in the hair, and lets go when the arm
    // leaves it in X.
    let mut readings = |count: usize| -> f64 {
        let sum: f64 = (0..count)
            .map(|_| cell.next().0.parse::<f64>().unwrap())
            .sum();
        sum / count as f64
    };
    let before = readings(50);
    let before_at = Instant::now();
    command(LineFault::Snag, 6.0, 0);
    let engaged_x = config.arm.engage_x_mm;
    arm.write_all(format!("$J=G90 X{engaged_x} Z120 F6000\n").as_bytes())
        .unwrap();
    let deadline = Instant::now() + TIMEOUT;
    while readings(10) < before + 5.0 {
        assert!(Instant::now() < deadline, "the snag never caught");
    }
    let held = readings(100) - before;
    // Less what the zero crept meanwhile, from the middle of one run of
    // readings to the middle of the other.
    let crept = config.rig.drift_n_per_s * (before_at.elapsed().as_secs_f64() - 0.025);
    assert!(
        (held - crept - 6.0).abs() < 0.1,
        "held {held} N, crept {crept} N"
    );
    arm.write_all(b"$J=G90 X0 F6000\n").unwrap();
    while readings(10) > before + 1.0 {
        assert!(Instant::now() < deadline, "the snag never let go");
    }

    rig.stop().unwrap();
    assert!(!Path::new(&config.sensor.port).exists());
    let record = std::fs::read_to_string(&config.rig.record).unwrap();
    let faults = rows(&record, "fault", "spike 25");
    let spikes = rows(&record, "spike", "25.0000");
    let cancels = rows(&record, "rt", "0x85");
    assert_eq!(
        (faults.len(), spikes.len(), cancels.len()),
        (1, 1, 1),
        "{record}"
    );
    // Commanded, then written, then answered: what the latency benchmark pairs.
    assert!(faults[0] < spikes[0] && spikes[0] < cancels[0], "{record}");
    assert_eq!(rows(&record, "fault", "stuck 100").len(), 1);
    assert_eq!(rows(&record, "fault", "silence 100").len(), 1);
    assert_eq!(rows(&record, "fault", "garbage 50").len(), 1);
    assert_eq!(rows(&record, "fault", "unplug 200").len(), 1);
    assert_eq!(rows(&record, "fault", "snag 6").len(), 1);

    drop((commands, node));
    // SAFETY: the rig's node is gone with its thread, and this test's with the drop.
    unsafe { instance.remove() };
    std::fs::remove_dir_all(&dir).unwrap();
}
