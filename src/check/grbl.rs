//! The GRBL board's items: its banner, the settings detangle relies on
//! (`$10`, `$20`, `$22` with the Alarm state, `$110`–`$112` against the
//! feeds, `$120`–`$122` as braking distances, `$130`–`$132` against the
//! reach) and the planner's size from an idle `Bf:` report.
//!
//! With the bridge stopped it opens `arm.port` and talks to the board
//! through the bridge's own [`Link`] and line parser
//! ([`detangle_arm::grbl`]); what the configuration asks of each axis is
//! the bridge's own [`Needs`]. A soft reset (`0x18`) is sent only at rest,
//! for the banner: while moving it would raise an alarm.

use std::time::{Duration, Instant};

use detangle_arm::board::{Board, Needs};
use detangle_arm::grbl::{self, MachineState, Response, SOFT_RESET, STATUS_QUERY, Status};
use detangle_arm::link::{Link, LinkError};
use detangle_shared::Config;
use detangle_shared::braking;
use detangle_shared::config::ArmConfig;
use detangle_shared::messages::{ArmPhase, ArmState};

use super::{Device, Item};

/// How long the board has to answer each question: grbl-sim's clock runs
/// at about 0.4 of real time, and a board that resets on open boots first.
const ANSWER: Duration = Duration::from_secs(3);
/// How long the line is listened to after it opens, for a board that
/// resets (and prints its banner) when its port opens.
const ON_OPEN: Duration = Duration::from_millis(300);

/// What the board said.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Probe {
    /// The version in its banner (`1.1h`).
    pub banner: Option<String>,
    /// A soft reset was sent for the banner.
    pub reset: bool,
    /// Its `$$` report.
    pub board: Board,
    /// Its latest status report as received.
    pub status_line: Option<String>,
    /// The state that report gave.
    pub state: Option<MachineState>,
    /// That report, when the bridge can read it whole.
    pub status: Option<Status>,
    /// Every `ALARM:n` seen.
    pub alarms: Vec<u16>,
}

impl Probe {
    /// Takes one line from the board.
    fn take(&mut self, line: &str) {
        match grbl::parse_line(line) {
            Ok(Response::Welcome(version)) => self.banner = Some(version),
            Ok(Response::Setting { number, value }) => self.board.record(number, value),
            Ok(Response::Alarm(code)) => self.alarms.push(code),
            Ok(Response::Status(status)) => {
                self.status_line = Some(line.into());
                self.state = Some(status.state);
                self.status = Some(status);
            }
            Err(_) if line.starts_with('<') => {
                // A report the bridge cannot read ($10 without MPos): its state still shows.
                let state = line[1..].split(['|', '>']).next().unwrap_or_default();
                self.status_line = Some(line.into());
                self.state = grbl::parse_state(state);
                self.status = None;
            }
            _ => {}
        }
    }

    /// True while the axes move (or may): no soft reset then.
    fn moving(&self) -> bool {
        matches!(
            self.state,
            Some(
                MachineState::Run
                    | MachineState::Jog
                    | MachineState::Home
                    | MachineState::Hold { complete: false }
            )
        )
    }
}

/// Reads lines into `probe` until one satisfies `done` or `timeout` passes;
/// true if one did.
fn wait(
    link: &mut Link,
    probe: &mut Probe,
    timeout: Duration,
    done: impl Fn(&str) -> bool,
) -> Result<bool, LinkError> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        for line in link.read_lines()? {
            probe.take(&line);
            if done(&line) {
                return Ok(true);
            }
        }
    }
    Ok(false)
}

fn is_status(line: &str) -> bool {
    line.starts_with('<')
}

/// Opens `arm.port` and asks the board for its banner, its settings and
/// its status.
pub fn probe(arm: &ArmConfig) -> Result<Probe, LinkError> {
    let mut link = Link::open(&arm.port, arm.baud)?;
    let mut probe = Probe::default();
    wait(&mut link, &mut probe, ON_OPEN, |_| false)?;
    link.write(&[STATUS_QUERY])?;
    wait(&mut link, &mut probe, ANSWER, is_status)?;
    if probe.banner.is_none() && !probe.moving() {
        link.write(&[SOFT_RESET])?;
        probe.reset = true;
        wait(&mut link, &mut probe, ANSWER, |l| l.starts_with("Grbl "))?;
    }
    link.write(format!("{}\n", Board::QUERY).as_bytes())?;
    wait(&mut link, &mut probe, ANSWER, |l| {
        l == "ok" || l.starts_with("error:")
    })?;
    link.write(&[STATUS_QUERY])?;
    wait(&mut link, &mut probe, ANSWER, is_status)?;
    Ok(probe)
}

/// The board's items, from `arm.port`; a port that does not open, or a
/// board that does not answer, is one failed item.
pub fn items(arm: &ArmConfig, config: &Config) -> Vec<Item> {
    let probe = match probe(arm) {
        Ok(probe) => probe,
        Err(e) => {
            return vec![Item::fail(
                Device::Grbl,
                "open",
                e.to_string(),
                "arm.port",
                "the GRBL board's device",
                "the device the board is on (a udev rule names it; ls /dev/serial/by-id)",
            )];
        }
    };
    let mut items = vec![banner(&probe, arm)];
    if !probe.board.is_read() {
        items.push(Item::fail(
            Device::Grbl,
            "$$",
            "no settings in answer to $$",
            "arm.port and arm.baud",
            "the GRBL board's device and its baud rate (115200)",
            "the board did not answer",
        ));
        return items;
    }
    let needs = Needs::from(config);
    items.extend([
        status_mask(&probe.board),
        soft_limits(&probe.board),
        homing(&probe),
        max_rates(&probe.board, &needs),
        braking(&probe.board, config),
        max_travel(&probe.board, &needs),
        planner(&probe),
    ]);
    items
}

fn banner(probe: &Probe, arm: &ArmConfig) -> Item {
    let asked = if probe.reset {
        "after a soft reset"
    } else {
        "on open"
    };
    match &probe.banner {
        Some(version) if version.starts_with("1.1") => {
            Item::pass(Device::Grbl, "banner", format!("Grbl {version} ({asked})"))
        }
        Some(version) => Item::fail(
            Device::Grbl,
            "banner",
            format!("Grbl {version} ({asked})"),
            "the board's firmware",
            "GRBL 1.1h",
            "the bridge speaks GRBL 1.1's protocol (jogs, realtime bytes)",
        ),
        None => Item::fail(
            Device::Grbl,
            "banner",
            format!(
                "no banner {asked} on {} at {} baud{}",
                arm.port,
                arm.baud,
                if probe.moving() {
                    " (the board is moving, so it was not reset)"
                } else {
                    ""
                }
            ),
            "arm.port and arm.baud",
            "the GRBL board's device at 115200",
            "GRBL prints `Grbl 1.1h ['$' for help]` when it resets",
        ),
    }
}

/// `$N`, or NaN when the report lacked it (every comparison then fails).
fn setting(board: &Board, number: u16) -> f64 {
    board.setting(number).unwrap_or(f64::NAN)
}

fn status_mask(board: &Board) -> Item {
    let mask = setting(board, 10);
    let text = format!("$10={mask}");
    if mask.is_finite() && (mask as u32) & 3 == 3 {
        return Item::pass(
            Device::Grbl,
            "$10",
            format!("{text}: MPos and Bf: in every report"),
        );
    }
    Item::fail(
        Device::Grbl,
        "$10",
        text,
        "$10",
        "3",
        "the bridge reads MPos (bit 0) and watches the planner's blocks in Bf: (bit 1)",
    )
}

fn soft_limits(board: &Board) -> Item {
    let value = setting(board, 20);
    let text = format!("$20={value}");
    if value == 0.0 {
        return Item::pass(Device::Grbl, "$20", format!("{text}: soft limits off"));
    }
    Item::fail(
        Device::Grbl,
        "$20",
        text,
        "$20",
        "0",
        "GRBL's soft limits allow only the negative machine space of homing, and detangle jogs to positive machine coordinates",
    )
}

fn homing(probe: &Probe) -> Item {
    let homing = setting(&probe.board, 22);
    let state = probe
        .state
        .map_or("no status".to_string(), |s| format!("{s:?}"));
    let text = format!("$22={homing}, state {state}");
    if probe.state.is_none() {
        return Item::fail(
            Device::Grbl,
            "$22",
            format!("{text}: no answer to ?"),
            "arm.port and arm.baud",
            "the GRBL board's device at 115200",
            "whether the board is in Alarm shows only in its status report",
        );
    }
    if probe.state != Some(MachineState::Alarm) {
        return Item::pass(Device::Grbl, "$22", text);
    }
    if homing == 1.0 {
        return Item::fail(
            Device::Grbl,
            "$22",
            format!("{text}: with homing on, GRBL boots locked until it is homed"),
            "the board's state",
            "homed: send $H with the axes clear (or $22=0 with the origin set by hand)",
            "the bridge refuses a board in Alarm; detangle never unlocks one with $X",
        );
    }
    Item::fail(
        Device::Grbl,
        "$22",
        format!(
            "{text}: an alarm is latched{}",
            probe
                .alarms
                .first()
                .map_or(String::new(), |c| format!(" (ALARM:{c})"))
        ),
        "the board's state",
        "unlocked by a person: find what raised the alarm, then $X",
        "the bridge refuses a board in Alarm; detangle never unlocks one",
    )
}

const AXES: [&str; 3] = ["X", "Y", "Z"];

/// True when a setting is below what is needed, or was not reported (NaN).
fn short_of(value: f64, needed: f64) -> bool {
    value.is_nan() || value < needed
}

/// `$first`–`$first+2` against what each axis X, Y, Z needs: the
/// settings as text, and the first axis short of its need (its setting's
/// number, the need and the keys that ask it).
fn per_axis(
    board: &Board,
    first: u16,
    needs: [(f64, &'static str); 3],
) -> (String, Option<(u16, f64, &'static str)>) {
    let mut text = vec![];
    let mut short = None;
    for (axis, (needed, keys)) in needs.into_iter().enumerate() {
        let number = first + axis as u16;
        let value = setting(board, number);
        text.push(format!("${number}={value}"));
        if short.is_none() && short_of(value, needed) {
            short = Some((number, needed, keys));
        }
    }
    (text.join(" "), short)
}

fn max_rates(board: &Board, needs: &Needs) -> Item {
    let (text, short) = per_axis(board, 110, needs.feeds());
    let Some((number, feed, keys)) = short else {
        return Item::pass(
            Device::Grbl,
            "$110-$112",
            format!("{text} mm/min: every feed fits"),
        );
    };
    Item::fail(
        Device::Grbl,
        "$110-$112",
        format!(
            "{text} mm/min: the {} axis is slower than {keys} ({feed} mm/min)",
            AXES[usize::from(number - 110)]
        ),
        format!("${number}"),
        feed.to_string(),
        format!("GRBL would clamp the feed; or lower {keys}"),
    )
}

/// How far GRBL runs after a stop byte from `speed` mm/s at `accel` mm/s²:
/// its step segment buffer at full speed, then braking,
/// `v · (40–50 ms) + v² / 2a`, shortest and longest, millimetres
/// ([`braking::stop_distance_mm`] at each end of [`braking::RUN_ON_S`]).
pub fn stop_distance_mm(speed: f64, accel: f64) -> (f64, f64) {
    let (short, long) = braking::RUN_ON_S;
    (
        braking::stop_distance_mm(speed, accel, short),
        braking::stop_distance_mm(speed, accel, long),
    )
}

/// The fastest speed GRBL reaches with `blocks` segments of `segment_mm`
/// queued, mm/s: it plans the last block it holds to end at rest.
pub fn queue_speed_limit(accel: f64, blocks: f64, segment_mm: f64) -> f64 {
    (2.0 * accel * blocks * segment_mm).sqrt()
}

fn braking(board: &Board, config: &Config) -> Item {
    let accels = [
        setting(board, 120),
        setting(board, 121),
        setting(board, 122),
    ];
    let stroke_v = config.controller.feed_mm_per_min / 60.0;
    let travel_v = config.arm.travel_feed_mm_per_min / 60.0;
    let z = accels[2];
    let slowest = accels.iter().copied().fold(f64::INFINITY, f64::min);
    let stroke = stop_distance_mm(stroke_v, z);
    let travel = stop_distance_mm(travel_v, slowest);
    let segment = config.arm.segment_mm;
    let cap = queue_speed_limit(slowest, 2.0, segment);
    let text = format!(
        "$120={} $121={} $122={} mm/s²: a stop runs {:.1}-{:.1} mm at the stroke's {stroke_v:.0} mm/s, {:.1}-{:.1} mm at the travel's {travel_v:.0} mm/s{}",
        accels[0],
        accels[1],
        accels[2],
        stroke.0,
        stroke.1,
        travel.0,
        travel.1,
        if travel_v > cap {
            format!(" (two segments queued cap travel at {cap:.0} mm/s)")
        } else {
            String::new()
        }
    );
    if short_of(slowest, f64::MIN_POSITIVE) {
        return Item::fail(
            Device::Grbl,
            "$120-$122",
            text,
            "$120-$122",
            "the axes' acceleration (2000 on the rig)",
            "an axis without acceleration never moves",
        );
    }
    if stroke_v > queue_speed_limit(z, 2.0, segment) {
        let needed = (stroke_v * stroke_v / (4.0 * segment)).ceil();
        return Item::fail(
            Device::Grbl,
            "$120-$122",
            format!("{text}: the stroke never reaches its feed"),
            "$122",
            needed.to_string(),
            format!(
                "with two {segment} mm segments queued GRBL plans to stop within them (or raise arm.segment_mm)"
            ),
        );
    }
    let back = config.arm.withdraw_back_mm;
    if stroke.1 > back {
        return Item::fail(
            Device::Grbl,
            "$120-$122",
            format!("{text}: farther than arm.withdraw_back_mm ({back} mm)"),
            "arm.withdraw_back_mm",
            stroke.1.ceil().to_string(),
            "a snagged brush backs up past where the STOP caught it (or raise $122)",
        );
    }
    Item::pass(Device::Grbl, "$120-$122", text)
}

fn max_travel(board: &Board, needs: &Needs) -> Item {
    let (text, short) = per_axis(board, 130, needs.reach());
    let Some((number, reach, keys)) = short else {
        return Item::pass(
            Device::Grbl,
            "$130-$132",
            format!("{text} mm: every target in reach"),
        );
    };
    Item::fail(
        Device::Grbl,
        "$130-$132",
        format!(
            "{text} mm: the {} axis is shorter than {keys} ({reach} mm)",
            AXES[usize::from(number - 130)]
        ),
        format!("${number}"),
        format!("{} (the axis's length, at least)", reach.ceil()),
        "the bridge jogs to machine coordinates up to there; or move the hair",
    )
}

fn planner(probe: &Probe) -> Item {
    let Some(status) = probe.status else {
        return Item::fail(
            Device::Grbl,
            "planner",
            probe
                .status_line
                .clone()
                .unwrap_or_else(|| "no status report".into()),
            "$10",
            "3",
            "the planner's size shows only in a report with Bf:",
        );
    };
    let Some(buffers) = status.buffers else {
        return Item::fail(
            Device::Grbl,
            "planner",
            "no Bf: in the status report",
            "$10",
            "3",
            "the planner's size shows only in a report with Bf:",
        );
    };
    let text = format!(
        "Bf:{},{} in {:?}: {} blocks",
        buffers.blocks_free,
        buffers.rx_free,
        status.state,
        buffers.blocks_free + 1
    );
    if matches!(status.state, MachineState::Idle | MachineState::Alarm) {
        return Item::pass(
            Device::Grbl,
            "planner",
            format!("{text}, which the bridge reads at connect"),
        );
    }
    Item::fail(
        Device::Grbl,
        "planner",
        format!("{text}; the planner's size shows only at rest"),
        "the board",
        "at rest (Idle), nothing queued",
        "the bridge reads the planner's size from a report at rest",
    )
}

/// The board while the bridge runs: the bridge checked `$$` when it
/// connected, so the item is its state.
pub fn bridge(arm: Option<ArmState>) -> Item {
    let Some(arm) = arm else {
        return Item::fail(
            Device::Grbl,
            "bridge",
            "detangle-arm runs but published no state",
            "the arm bridge",
            "a restart: systemctl restart detangle-arm",
            "its log says why (journalctl -u detangle-arm)",
        );
    };
    let text = format!(
        "the bridge is {:?} at X {:.1} Z {:.1}",
        arm.phase, arm.x_mm, arm.z_mm
    );
    if matches!(arm.phase, ArmPhase::Fault | ArmPhase::Connecting) {
        return Item::fail(
            Device::Grbl,
            "bridge",
            text,
            "the board",
            "what journalctl -u detangle-arm names",
            "stop detangle-arm and run detangle check again to read the board itself",
        );
    }
    Item::pass(
        Device::Grbl,
        "bridge",
        format!("{text}; it checked the board's $$ when it connected"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_runs_on_through_the_segment_buffer_then_brakes() {
        // docs/firmware.md: 6.50-7.50 mm from 100 mm/s, 25.63-28.13 mm
        // from 250 mm/s, at 2000 mm/s².
        let (lo, hi) = stop_distance_mm(100.0, 2000.0);
        assert!((lo - 6.5).abs() < 1e-9 && (hi - 7.5).abs() < 1e-9);
        let (lo, hi) = stop_distance_mm(250.0, 2000.0);
        assert!((lo - 25.625).abs() < 1e-9 && (hi - 28.125).abs() < 1e-9);
    }

    #[test]
    fn two_queued_segments_cap_the_speed() {
        // 10 mm of queue at 2000 mm/s²: 200 mm/s, below the 250 of travel.
        assert!((queue_speed_limit(2000.0, 2.0, 5.0) - 200.0).abs() < 1e-9);
    }

    #[test]
    fn a_report_without_mpos_still_gives_its_state() {
        let mut probe = Probe::default();
        probe.take("<Alarm|WPos:0.000,0.000,0.000|FS:0,0>");
        assert_eq!(probe.state, Some(MachineState::Alarm));
        assert_eq!(probe.status, None);
        probe.take("<Idle|MPos:0.000,0.000,0.000|Bf:15,128|FS:0,0>");
        assert_eq!(probe.status.unwrap().buffers.unwrap().blocks_free, 15);
        probe.take("Grbl 1.1h ['$' for help]");
        probe.take("$110=500.000");
        probe.take("ALARM:3");
        assert_eq!(probe.banner.as_deref(), Some("1.1h"));
        assert_eq!(probe.board.setting(110), Some(500.0));
        assert_eq!(probe.alarms, [3]);
    }

    fn board(settings: &[(u16, f64)]) -> Board {
        let mut board = Board::default();
        for &(n, v) in settings {
            board.record(n, v);
        }
        board
    }

    #[test]
    fn each_setting_that_does_not_fit_names_itself() {
        let config = Config::default();
        let needs = Needs::from(&config);
        let mut good = vec![(10, 3.0), (20, 0.0), (22, 0.0)];
        for axis in 0..3 {
            good.push((110 + axis, 20_000.0));
            good.push((120 + axis, 2000.0));
            good.push((130 + axis, 1000.0));
        }
        let fits = board(&good);
        assert!(status_mask(&fits).pass && soft_limits(&fits).pass);
        assert!(max_rates(&fits, &needs).pass && max_travel(&fits, &needs).pass);
        assert!(
            braking(&fits, &config).pass,
            "{:?}",
            braking(&fits, &config)
        );
        let with = |n: u16, v: f64| {
            let mut b = fits.clone();
            b.record(n, v);
            b
        };
        assert_eq!(status_mask(&with(10, 1.0)).fix.unwrap().value, "3");
        assert_eq!(soft_limits(&with(20, 1.0)).fix.unwrap().setting, "$20");
        let slow = max_rates(&with(111, 500.0), &needs).fix.unwrap();
        assert_eq!(
            (slow.setting.as_str(), slow.value.as_str()),
            ("$111", "15000")
        );
        let short = max_travel(&with(132, 200.0), &needs).fix.unwrap();
        assert_eq!(short.setting, "$132");
        // 100 mm/s needs 500 mm/s² to reach its feed within two 5 mm segments.
        let soft = braking(&with(122, 400.0), &config).fix.unwrap();
        assert_eq!(
            (soft.setting.as_str(), soft.value.as_str()),
            ("$122", "500")
        );
        let mut tight = config.clone();
        tight.arm.withdraw_back_mm = 5.0;
        assert_eq!(
            braking(&fits, &tight).fix.unwrap().setting,
            "arm.withdraw_back_mm"
        );
    }
}
