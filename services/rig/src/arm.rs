//! The arm the rig presents on `arm.port` (`rig.arm`): its own model of
//! GRBL 1.1, or the real GRBL 1.1h firmware, to which the rig relays the
//! client's bytes unchanged and whose replies it relays back.
//!
//! Either way the loop in [`sim`](crate::sim) sees one interface: bytes
//! in, time passing, replies out, what was received (for the record), and
//! where the brush is. With the firmware, the position is the firmware's
//! own (its step trace) and the state is the one its latest status report
//! gave.

use crate::firmware::Firmware;
use crate::franky::FrankySim;
use crate::grbl::{CYCLE_START, Event, FEED_HOLD, Grbl, JOG_CANCEL, SOFT_RESET, STATUS_QUERY};
use crate::motion::Vec3;

/// The arm's controller.
#[derive(Debug)]
pub enum Arm {
    /// The rig's model, stepped with the simulation.
    Model(Grbl),
    /// The real firmware, running on its own terminal.
    Firmware(Relay),
    /// A Franka FR3 in franky-sim, reached by the bridge over the network,
    /// not through `arm.port`.
    FrankySim(FrankySim),
}

impl Arm {
    /// The limit pin changed (noise, a switch knocked): the model acts as
    /// GRBL does; grbl-sim has no switches to change.
    pub fn limit_pin_changed(&mut self) {
        match self {
            Arm::Model(grbl) => grbl.limit_pin_changed(),
            Arm::Firmware(_) => tracing::warn!("grbl-sim has no limit switches: ignored"),
            Arm::FrankySim(_) => tracing::warn!("the FR3 has no limit switches: ignored"),
        }
    }

    /// Takes the bytes the client wrote.
    pub fn receive(&mut self, bytes: &[u8]) {
        match self {
            Arm::Model(grbl) => grbl.receive(bytes),
            Arm::Firmware(relay) => relay.receive(bytes),
            // The FR3 is not on the terminal: whatever is written there is lost.
            Arm::FrankySim(_) => {}
        }
    }

    /// Lets `dt_s` seconds pass: the model steps, the firmware's replies
    /// and step trace are read.
    pub fn step(&mut self, dt_s: f64) {
        match self {
            Arm::Model(grbl) => grbl.step(dt_s),
            Arm::Firmware(relay) => relay.poll(),
            Arm::FrankySim(sim) => sim.poll(),
        }
    }

    /// Replies for the client produced since the last call.
    pub fn take_output(&mut self) -> Vec<u8> {
        match self {
            Arm::Model(grbl) => grbl.take_output(),
            Arm::Firmware(relay) => std::mem::take(&mut relay.output),
            Arm::FrankySim(_) => Vec::new(),
        }
    }

    /// What the controller received since the last call.
    pub fn take_events(&mut self) -> Vec<Event> {
        match self {
            Arm::Model(grbl) => grbl.take_events(),
            Arm::Firmware(relay) => std::mem::take(&mut relay.events),
            Arm::FrankySim(_) => Vec::new(),
        }
    }

    /// Machine position, millimetres.
    pub fn position(&self) -> Vec3 {
        match self {
            Arm::Model(grbl) => grbl.position(),
            Arm::Firmware(relay) => relay.rest_position.unwrap_or(relay.firmware.position()),
            Arm::FrankySim(sim) => sim.position(),
        }
    }

    /// Speed along the path, millimetres per minute.
    pub fn speed_mm_per_min(&self) -> f64 {
        match self {
            Arm::Model(grbl) => grbl.speed_mm_per_min(),
            Arm::Firmware(relay) if relay.rest_position.is_some() => 0.0,
            Arm::Firmware(relay) => relay.firmware.speed_mm_per_s() * 60.0,
            Arm::FrankySim(sim) => sim.speed_mm_per_s() * 60.0,
        }
    }

    /// The arm's newest status says its motion has ended: the arm's own
    /// word, which its position alone does not give (see [`Relay`]).
    pub fn reports_rest(&self) -> bool {
        match self {
            Arm::FrankySim(sim) => sim.at_rest(),
            _ => is_rest(self.state_name()),
        }
    }

    /// The machine state as a status report names it (`Idle`, `Jog`, `Hold:0`…).
    pub fn state_name(&self) -> &str {
        match self {
            Arm::Model(grbl) => grbl.state().name(),
            Arm::Firmware(relay) => &relay.state,
            Arm::FrankySim(sim) if sim.at_rest() => "Idle",
            Arm::FrankySim(_) => "Run",
        }
    }

    /// True while the firmware runs (always, for the model).
    pub fn is_alive(&mut self) -> bool {
        match self {
            Arm::Model(_) => true,
            Arm::Firmware(relay) => relay.firmware.is_running(),
            Arm::FrankySim(sim) => sim.is_alive(),
        }
    }

    /// The hair's pull on the brush, newtons, for an arm that feels it.
    pub fn pull(&mut self, force_n: f64) {
        if let Arm::FrankySim(sim) = self {
            sim.pull(force_n);
        }
    }
}

/// The real firmware between the client's terminal and the rig.
#[derive(Debug)]
pub struct Relay {
    firmware: Firmware,
    /// The line being received from the client, for the record.
    line: Vec<u8>,
    /// Replies being read from the firmware, up to the end of a line, for its state.
    reply: Vec<u8>,
    state: String,
    /// Where the newest status report puts the arm, while that report says
    /// it is at rest and no trace row has come since: the firmware's own
    /// word, which the step trace can lag at rest (see
    /// [`Firmware::follow_trace`]).
    rest_position: Option<Vec3>,
    output: Vec<u8>,
    events: Vec<Event>,
}

impl Relay {
    /// Relays to `firmware`, which is at rest.
    pub fn new(firmware: Firmware) -> Relay {
        Relay {
            firmware,
            line: Vec::new(),
            reply: Vec::new(),
            state: "Idle".into(),
            rest_position: None,
            output: Vec::new(),
            events: Vec::new(),
        }
    }

    /// The firmware's terminal, for the loop to wake on its replies.
    pub fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
        self.firmware.fd()
    }

    /// Forwards the client's bytes, noting realtime bytes and whole lines
    /// as they pass (a line is recorded when it reaches the firmware, which
    /// may run it later).
    fn receive(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            match byte {
                STATUS_QUERY | FEED_HOLD | CYCLE_START | JOG_CANCEL | SOFT_RESET => {
                    self.events.push(Event::Realtime(byte))
                }
                b'\n' => {
                    let line = String::from_utf8_lossy(&self.line)
                        .trim_end_matches('\r')
                        .to_string();
                    self.line.clear();
                    self.events.push(Event::Line(line));
                }
                _ => self.line.push(byte),
            }
        }
        self.firmware.write(bytes);
    }

    /// Reads the firmware's replies (noting the state and, at rest, the
    /// position of each status report) and its step trace.
    fn poll(&mut self) {
        if self.firmware.follow_trace() {
            self.rest_position = None;
        }
        let mut buf = [0u8; 1024];
        while let Ok(n) = self.firmware.read(&mut buf) {
            if n == 0 {
                break;
            }
            self.output.extend_from_slice(&buf[..n]);
            self.reply.extend_from_slice(&buf[..n]);
        }
        // Only the newest status report's state matters.
        if let Some(end) = self.reply.iter().rposition(|&b| b == b'\n') {
            let newest = self.reply[..end]
                .rsplit(|&b| b == b'\n')
                .find_map(|line| line.strip_prefix(b"<"));
            if let Some(report) = newest {
                let state = report
                    .split(|&b| b == b'|' || b == b'>')
                    .next()
                    .unwrap_or_default();
                self.state = String::from_utf8_lossy(state).into_owned();
                self.rest_position = is_rest(&self.state)
                    .then(|| machine_position(report))
                    .flatten();
            }
            self.reply.drain(..=end);
        }
    }
}

/// A status report's state that says the motion has ended: `Idle`, or a
/// hold that has come to rest.
fn is_rest(state: &str) -> bool {
    matches!(state, "Idle" | "Hold:0")
}

/// The `MPos:` field of a status report's body (after its `<`), if it has
/// one (`$10` may ask for `WPos:` instead).
fn machine_position(report: &[u8]) -> Option<Vec3> {
    let text = std::str::from_utf8(report).ok()?;
    let field = text
        .trim_end_matches('>')
        .split('|')
        .find_map(|field| field.strip_prefix("MPos:"))?;
    let mut axes = field.split(',').map(|axis| axis.parse::<f64>().ok());
    Some([axes.next()??, axes.next()??, axes.next()??])
}

#[cfg(test)]
mod tests {
    use super::machine_position;

    #[test]
    fn a_status_report_gives_its_machine_position() {
        let report = b"Idle|MPos:30.000,0.000,198.320|FS:0,0>";
        assert_eq!(machine_position(report), Some([30.0, 0.0, 198.32]));
        assert_eq!(
            machine_position(b"Idle|WPos:1.000,2.000,3.000|FS:0,0>"),
            None
        );
        assert_eq!(machine_position(b"Idle|MPos:1.000,2.000|FS:0,0>"), None);
    }
}
