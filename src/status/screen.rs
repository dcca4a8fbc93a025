//! The screen `detangle status` prints: a line per process, then the
//! safety state, the force, the sensor, the arm, the session and the
//! controller, each read the way a person at the robot PC reads it.

use super::{ConfigSource, SessionPhase, SessionState, Status, StopCause};

/// An age for people: milliseconds under a second, then seconds, minutes, hours.
pub fn format_age(ms: f64) -> String {
    if ms < 1000.0 {
        format!("{ms:.0} ms")
    } else if ms < 60_000.0 {
        format!("{:.1} s", ms / 1e3)
    } else if ms < 3_600_000.0 {
        let s = (ms / 1e3) as u64;
        format!("{} min {} s", s / 60, s % 60)
    } else {
        let min = (ms / 60_000.0) as u64;
        format!("{} h {} min", min / 60, min % 60)
    }
}

/// A Unix time in milliseconds as `HH:MM:SS UTC`.
pub fn format_utc(unix_ms: u64) -> String {
    let s = (unix_ms / 1000) % 86_400;
    format!("{:02}:{:02}:{:02} UTC", s / 3600, (s / 60) % 60, s % 60)
}

/// The screen: one line per process, then safety, force, sensor, arm, session.
pub fn render(status: &Status, source: &ConfigSource) -> String {
    let mut out = format!(
        "detangle status: {}; instance {} in {}; listened {} ms\n",
        source.describe(),
        status.prefix,
        status.root_path,
        status.window_ms
    );
    for p in &status.processes {
        let line = match (p.alive, p.heartbeat_age_ms, p.pid) {
            (true, Some(age), Some(pid)) => {
                format!("alive    heartbeat {} ago, pid {pid}", format_age(age))
            }
            _ => format!("MISSING  no heartbeat in {} ms", status.window_ms),
        };
        out += &format!("  {:<12}{line}\n", p.name);
    }
    out += &match &status.safety {
        None => "safety      no safety state heard: is the watchdog running?\n".into(),
        Some(s) if !s.latched => format!(
            "safety      clear (published {} ago)\n",
            format_age(s.age_ms)
        ),
        Some(s) => {
            let mut line = format!("safety      STOP LATCHED: {}", s.cause_text);
            if s.force_n != 0.0 {
                line += &format!(", {:.2} N", s.force_n);
            }
            if let (Some(age), Some(unix)) = (s.latched_age_s, s.latched_unix_ms) {
                line += &format!(", at {} ({} ago)", format_utc(unix), format_age(age * 1e3));
            }
            if s.withdraw_allowed {
                line += "; withdrawing the brush allowed";
            }
            line + "\n"
        }
    };
    out += &match &status.force {
        None => "force       no sample heard\n".into(),
        Some(f) => format!(
            "force       {:.3} N, {} ago (sample {}; {} samples in {} ms)\n",
            f.force_n,
            format_age(f.age_ms),
            f.sequence,
            f.samples_in_window,
            status.window_ms
        ),
    };
    out += &match &status.sensor_health {
        None => "sensor      no health heard\n".into(),
        Some(h) => {
            let rejected: Vec<String> = h
                .rejected
                .iter()
                .filter(|(_, n)| **n > 0)
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            format!(
                "sensor      link {:?} (opened {}), {} samples, {} lost, rejected: {}; zero {:.6}, tare {:?}\n",
                h.link,
                h.opened,
                h.samples,
                h.lost,
                if rejected.is_empty() {
                    "none".into()
                } else {
                    rejected.join(", ")
                },
                h.zero,
                h.tare
            )
        }
    };
    out += &match &status.arm {
        None => "arm         no state heard\n".into(),
        Some(a) => {
            let mut line = format!(
                "arm         {:?}, motion {}, z {:.2} mm, x {:.2} mm ({} ago)",
                a.phase,
                a.motion,
                a.z_mm,
                a.x_mm,
                format_age(a.age_ms)
            );
            if a.stop_cause != StopCause::None {
                line += &format!("; stopped: {}", a.stop_cause.describe());
            }
            line + "\n"
        }
    };
    let s = &status.session;
    out += &match (&s.last_report, s.outcome) {
        (Some(r), Some(outcome)) => {
            let section = match (s.section, &s.section_name) {
                (Some(i), Some(name)) => format!("section {i} ({name})"),
                (Some(i), None) => format!("section {i}"),
                _ => "no section".into(),
            };
            let now = match s.stroke {
                Some(n) => format!("stroke {n} under way"),
                None => outcome.describe().to_string(),
            };
            format!(
                "session     {section}, {now}; last report: stroke {}, peak {:.2} N{}, {} ago\n",
                r.stroke,
                r.peak_force_n,
                if r.stopped { ", stopped" } else { "" },
                format_age(r.age_s * 1e3)
            )
        }
        _ => "session     no stroke reported yet\n".into(),
    };
    out += &sessions_line(status.sessions.as_ref());
    out
}

/// The controller's line: the session running, or at rest and how the
/// last one ended.
pub(super) fn sessions_line(state: Option<&SessionState>) -> String {
    let Some(s) = state else {
        return "controller  no state heard\n".into();
    };
    let session = format!(
        "session {} ({} mm, {}, {} strokes)",
        s.session_id,
        s.hair_length_mm,
        s.strategy.name(),
        s.strokes
    );
    match s.phase {
        SessionPhase::Running => format!("controller  {session} running\n"),
        SessionPhase::Stopping => {
            format!("controller  {session} ends after its current stroke\n")
        }
        SessionPhase::Idle if s.session_id == 0 => {
            "controller  at rest, no session yet; `detangle session start` starts one\n".into()
        }
        SessionPhase::Idle => format!(
            "controller  at rest; last {session}: {}\n",
            s.outcome.describe()
        ),
    }
}
