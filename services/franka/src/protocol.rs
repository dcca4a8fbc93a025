//! libfranka's network protocol, as the FR3's control unit speaks it at
//! version 10 (libfranka 0.15 and later, and franky-sim): commands and
//! their answers on TCP port 1337, each behind a 12-byte header; the
//! robot's state to the client on UDP every millisecond, and the client's
//! motion command back on UDP, answering that state's message id.
//!
//! Everything is little-endian and packed. The robot state is sent in
//! single precision; the command and the TCP requests in double. This
//! module only encodes and decodes; [`crate::connection`] moves the bytes.

use thiserror::Error;

/// The protocol version this module speaks; the robot answers `Connect`
/// with its own, and a different one is refused.
pub const VERSION: u16 = 10;
/// The robot's TCP command port.
pub const COMMAND_PORT: u16 = 1337;
/// Bytes of every TCP message's header: command, command id, total size.
pub const HEADER_BYTES: usize = 12;

/// The TCP commands detangle sends, by libfranka's numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Command {
    /// Opens the session: the client's version and UDP port.
    Connect = 0,
    /// Starts a motion generator; answered once when it starts and once
    /// when it ends.
    Move = 1,
    /// Ends the running motion with the robot's own deceleration.
    StopMove = 2,
    /// Sets the contact and collision thresholds (the reflexes').
    SetCollisionBehavior = 3,
    /// Clears a reflex so the robot may move again.
    AutomaticErrorRecovery = 10,
}

impl Command {
    fn from_u32(value: u32) -> Option<Command> {
        [
            Command::Connect,
            Command::Move,
            Command::StopMove,
            Command::SetCollisionBehavior,
            Command::AutomaticErrorRecovery,
        ]
        .into_iter()
        .find(|c| *c as u32 == value)
    }
}

/// `Move`'s answers (libfranka's `Move::Status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveStatus {
    /// The motion ended as asked.
    Success,
    /// The motion generator runs: commands are awaited on UDP.
    MotionStarted,
    /// Ended by `StopMove` or another motion.
    Preempted,
    /// Ended or refused by the robot's safety functions, a reflex, the
    /// emergency stop, bad input, or anything else; the number is the
    /// robot's.
    Aborted(u8),
}

impl MoveStatus {
    /// The status byte's meaning.
    pub fn from_u8(value: u8) -> MoveStatus {
        match value {
            0 => MoveStatus::Success,
            1 => MoveStatus::MotionStarted,
            2 => MoveStatus::Preempted,
            other => MoveStatus::Aborted(other),
        }
    }

    /// The robot's reason for an aborted or refused motion.
    pub fn describe(self) -> &'static str {
        match self {
            MoveStatus::Success => "success",
            MoveStatus::MotionStarted => "motion started",
            MoveStatus::Preempted => "preempted",
            MoveStatus::Aborted(3) => "preempted: safety functions activated",
            MoveStatus::Aborted(4) => "rejected: safety functions activated",
            MoveStatus::Aborted(5) => "rejected: command not possible",
            MoveStatus::Aborted(6) => "rejected: start at a singular pose",
            MoveStatus::Aborted(7) => "rejected: invalid argument",
            MoveStatus::Aborted(8) => "aborted by a reflex",
            MoveStatus::Aborted(9) => "aborted by the emergency stop",
            MoveStatus::Aborted(10) => "aborted: input error",
            MoveStatus::Aborted(_) => "aborted",
        }
    }
}

/// A message that did not decode, with what was wrong.
#[derive(Debug, Error, PartialEq)]
pub enum WireError {
    /// Fewer bytes than the message needs.
    #[error("{what}: {got} bytes, {needed} needed")]
    Short {
        /// The message.
        what: &'static str,
        /// Bytes received.
        got: usize,
        /// Bytes its layout holds.
        needed: usize,
    },
    /// A header whose size is smaller than a header.
    #[error("a TCP header gives a size of {0} bytes, less than the header itself")]
    BadSize(u32),
    /// A command number detangle never sent.
    #[error("a TCP answer to command {0}, which detangle does not send")]
    UnknownCommand(u32),
}

/// One answer read from the TCP stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// The command answered.
    pub command: Command,
    /// The id the request carried.
    pub command_id: u32,
    /// The status byte (the first of the payload), 0 for success.
    pub status: u8,
    /// The payload after the status byte.
    pub rest: Vec<u8>,
}

/// Splits the first whole answer off `buffer`, if one has arrived.
pub fn take_answer(buffer: &mut Vec<u8>) -> Result<Option<Answer>, WireError> {
    if buffer.len() < HEADER_BYTES {
        return Ok(None);
    }
    let command = u32_at(buffer, 0);
    let command_id = u32_at(buffer, 4);
    let size = u32_at(buffer, 8);
    if (size as usize) < HEADER_BYTES {
        return Err(WireError::BadSize(size));
    }
    if buffer.len() < size as usize {
        return Ok(None);
    }
    let payload: Vec<u8> = buffer.drain(..size as usize).skip(HEADER_BYTES).collect();
    let command = Command::from_u32(command).ok_or(WireError::UnknownCommand(command))?;
    let (status, rest) = match payload.split_first() {
        Some((status, rest)) => (*status, rest.to_vec()),
        None => (0, Vec::new()),
    };
    Ok(Some(Answer {
        command,
        command_id,
        status,
        rest,
    }))
}

/// A request: the header, then `payload`.
pub fn request(command: Command, command_id: u32, payload: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(HEADER_BYTES + payload.len());
    bytes.extend_from_slice(&(command as u32).to_le_bytes());
    bytes.extend_from_slice(&command_id.to_le_bytes());
    bytes.extend_from_slice(&((HEADER_BYTES + payload.len()) as u32).to_le_bytes());
    bytes.extend_from_slice(payload);
    bytes
}

/// `Connect`: the protocol version and the UDP port the state goes to.
pub fn connect(command_id: u32, udp_port: u16) -> Vec<u8> {
    let mut payload = VERSION.to_le_bytes().to_vec();
    payload.extend_from_slice(&udp_port.to_le_bytes());
    request(Command::Connect, command_id, &payload)
}

/// The robot's protocol version in its answer to `Connect`.
pub fn connect_version(answer: &Answer) -> Result<u16, WireError> {
    // The status is a u16 here, its high byte the first of `rest`.
    match answer.rest.get(1..3) {
        Some(version) => Ok(u16::from_le_bytes([version[0], version[1]])),
        None => Err(WireError::Short {
            what: "the answer to Connect",
            got: answer.rest.len() + 1,
            needed: 4,
        }),
    }
}

/// `Move` with an external Cartesian velocity generator under the robot's
/// joint impedance controller, with libfranka's default deviations
/// (translation 10 m, rotation 3.12 rad, elbow 2π: the generator's own
/// path is not checked against a planned one).
pub fn move_cartesian_velocity(command_id: u32) -> Vec<u8> {
    const JOINT_IMPEDANCE: u32 = 0;
    const CARTESIAN_VELOCITY: u32 = 3;
    let mut payload = JOINT_IMPEDANCE.to_le_bytes().to_vec();
    payload.extend_from_slice(&CARTESIAN_VELOCITY.to_le_bytes());
    for _ in 0..2 {
        for deviation in [10.0f64, 3.12, 2.0 * std::f64::consts::PI] {
            payload.extend_from_slice(&deviation.to_le_bytes());
        }
    }
    request(Command::Move, command_id, &payload)
}

/// `StopMove`: no payload.
pub fn stop_move(command_id: u32) -> Vec<u8> {
    request(Command::StopMove, command_id, &[])
}

/// `AutomaticErrorRecovery`: no payload.
pub fn automatic_error_recovery(command_id: u32) -> Vec<u8> {
    request(Command::AutomaticErrorRecovery, command_id, &[])
}

/// `SetCollisionBehavior` with one force threshold for every Cartesian
/// axis and phase, lower (contact) and upper (reflex) alike in force, and
/// the joint torques' thresholds left generous so that the force is what
/// trips: each joint at `torque_nm`.
pub fn set_collision_behavior(command_id: u32, force_n: f64, torque_nm: [f64; 7]) -> Vec<u8> {
    let mut payload = Vec::with_capacity(52 * 8);
    for _ in 0..4 {
        for torque in torque_nm {
            payload.extend_from_slice(&torque.to_le_bytes());
        }
    }
    for _ in 0..4 {
        for axis in 0..6 {
            // The torque axes of the Cartesian wrench keep the torque
            // thresholds' generosity: a brush pulls, it does not twist.
            let threshold = if axis < 3 { force_n } else { torque_nm[6] };
            payload.extend_from_slice(&threshold.to_le_bytes());
        }
    }
    request(Command::SetCollisionBehavior, command_id, &payload)
}

/// How many single-precision numbers each field of the robot state holds,
/// in order: the layout of the state datagram after its message id.
const STATE_FIELDS: [(&str, usize); 44] = [
    ("O_T_EE", 16),
    ("O_T_EE_d", 16),
    ("F_T_EE", 16),
    ("EE_T_K", 16),
    ("F_T_NE", 16),
    ("NE_T_EE", 16),
    ("m_ee", 1),
    ("I_ee", 9),
    ("F_x_Cee", 3),
    ("m_load", 1),
    ("I_load", 9),
    ("F_x_Cload", 3),
    ("elbow", 2),
    ("elbow_d", 2),
    ("tau_J", 7),
    ("tau_J_d", 7),
    ("dtau_J", 7),
    ("q", 7),
    ("q_d", 7),
    ("dq", 7),
    ("dq_d", 7),
    ("ddq_d", 7),
    ("joint_contact", 7),
    ("cartesian_contact", 6),
    ("joint_collision", 7),
    ("cartesian_collision", 6),
    ("tau_ext_hat_filtered", 7),
    ("O_F_ext_hat_K", 6),
    ("K_F_ext_hat_K", 6),
    ("O_dP_EE_d", 6),
    ("O_ddP_O", 3),
    ("elbow_c", 2),
    ("delbow_c", 2),
    ("ddelbow_c", 2),
    ("O_T_EE_c", 16),
    ("O_dP_EE_c", 6),
    ("O_ddP_EE_c", 6),
    ("theta", 7),
    ("dtheta", 7),
    ("accelerometer_top", 18),
    ("accelerometer_bottom", 18),
    // The three below are bytes, not floats: counted apart.
    ("motion_generator_mode", 0),
    ("controller_mode", 0),
    ("errors", 0),
];

/// Error and reflex flags the robot sends (libfranka's `franka::Errors`).
pub const ERROR_FLAGS: usize = 41;
/// Bytes of a state datagram: the message id, the floats, the two modes,
/// the errors and reflex reasons, the robot mode and the command success
/// rate.
pub const STATE_BYTES: usize = 8 + 4 * float_count() + 2 + 2 * ERROR_FLAGS + 1 + 4;

const fn float_count() -> usize {
    let mut total = 0;
    let mut i = 0;
    while i < STATE_FIELDS.len() {
        total += STATE_FIELDS[i].1;
        i += 1;
    }
    total
}

/// Where a field's first float lies in the datagram, bytes.
const fn offset(name: &str) -> usize {
    let mut at = 8;
    let mut i = 0;
    while i < STATE_FIELDS.len() {
        if const_eq(STATE_FIELDS[i].0, name) {
            return at;
        }
        at += 4 * STATE_FIELDS[i].1;
        i += 1;
    }
    panic!("no such field")
}

const fn const_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// The robot's mode (libfranka's `RobotMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotMode {
    /// Not one of the others (starting, the brakes closed…).
    Other,
    /// At rest, ready for a motion.
    Idle,
    /// A motion generator or controller runs.
    Move,
    /// Being guided by hand.
    Guiding,
    /// A reflex stopped it: it moves again after error recovery.
    Reflex,
    /// The user stop (the enabling device or the external stop) is pressed.
    UserStopped,
    /// Recovering from an error.
    AutomaticErrorRecovery,
}

impl RobotMode {
    fn from_u8(value: u8) -> RobotMode {
        match value {
            1 => RobotMode::Idle,
            2 => RobotMode::Move,
            3 => RobotMode::Guiding,
            4 => RobotMode::Reflex,
            5 => RobotMode::UserStopped,
            6 => RobotMode::AutomaticErrorRecovery,
            _ => RobotMode::Other,
        }
    }
}

/// The parts of one robot state detangle uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// The robot's message counter; the command answering this state carries it.
    pub message_id: u64,
    /// The TCP's position in the base frame, metres (the translation of `O_T_EE`).
    pub position_m: [f64; 3],
    /// Measured joint velocities, radians per second.
    pub dq: [f64; 7],
    /// The estimated external wrench on the TCP in the base frame (force
    /// in newtons, then torque in newton metres): what the environment
    /// (here, the hair) exerts on the robot.
    pub wrench: [f64; 6],
    /// The robot's mode.
    pub mode: RobotMode,
    /// The reflexes that stopped the last motion, by flag number.
    pub reflex: [bool; ERROR_FLAGS],
}

impl RobotState {
    /// Decodes a state datagram.
    pub fn decode(datagram: &[u8]) -> Result<RobotState, WireError> {
        if datagram.len() < STATE_BYTES {
            return Err(WireError::Short {
                what: "a robot state",
                got: datagram.len(),
                needed: STATE_BYTES,
            });
        }
        let floats = |name: &str, count: usize| -> Vec<f64> {
            let at = offset(name);
            (0..count).map(|i| f32_at(datagram, at + 4 * i)).collect()
        };
        let pose = floats("O_T_EE", 16);
        let bytes_at = 8 + 4 * float_count();
        let reflex_at = bytes_at + 2 + ERROR_FLAGS;
        Ok(RobotState {
            message_id: u64::from_le_bytes(datagram[..8].try_into().expect("8 bytes")),
            position_m: [pose[12], pose[13], pose[14]],
            dq: floats("dq", 7).try_into().expect("7 joints"),
            wrench: floats("O_F_ext_hat_K", 6).try_into().expect("6 axes"),
            mode: RobotMode::from_u8(datagram[reflex_at + ERROR_FLAGS]),
            reflex: std::array::from_fn(|i| datagram[reflex_at + i] != 0),
        })
    }

    /// The external force's magnitude, newtons.
    pub fn force_n(&self) -> f64 {
        self.wrench[..3].iter().map(|f| f * f).sum::<f64>().sqrt()
    }

    /// The fastest joint's speed, radians per second.
    pub fn fastest_joint(&self) -> f64 {
        self.dq.iter().fold(0.0, |fastest, v| v.abs().max(fastest))
    }
}

/// Names of the reflex flags detangle tells apart; the rest are named by number.
pub fn reflex_name(flag: usize) -> String {
    match flag {
        6 => "joint_reflex".into(),
        7 => "cartesian_reflex".into(),
        31 => "communication_constraints_violation".into(),
        other => format!("error flag {other}"),
    }
}

/// Bytes of a motion command datagram.
pub const COMMAND_BYTES: usize = 8 + 8 * (7 + 7 + 16 + 6 + 2) + 2 + 8 * 7 + 1;

/// The UDP command answering state `message_id`: the TCP's velocity in the
/// base frame (metres and radians per second), and whether the motion
/// generator has finished.
pub fn velocity_command(message_id: u64, velocity: [f64; 6], finished: bool) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(COMMAND_BYTES);
    bytes.extend_from_slice(&message_id.to_le_bytes());
    let zeros = |bytes: &mut Vec<u8>, n: usize| bytes.extend(std::iter::repeat_n(0u8, 8 * n));
    // q_c, dq_c and O_T_EE_c are not read in a Cartesian velocity motion.
    zeros(&mut bytes, 7 + 7 + 16);
    for v in velocity {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    zeros(&mut bytes, 2);
    bytes.push(0);
    bytes.push(u8::from(finished));
    zeros(&mut bytes, 7);
    bytes.push(0);
    bytes
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"))
}

fn f32_at(bytes: &[u8], at: usize) -> f64 {
    f64::from(f32::from_le_bytes(
        bytes[at..at + 4].try_into().expect("4 bytes"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A state datagram with `fields` set, every other float 0.
    fn state_with(fields: &[(&str, &[f32])], mode: u8, reflex: &[usize]) -> Vec<u8> {
        let mut bytes = vec![0u8; STATE_BYTES];
        bytes[..8].copy_from_slice(&42u64.to_le_bytes());
        for (name, values) in fields {
            for (i, v) in values.iter().enumerate() {
                let at = offset(name) + 4 * i;
                bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
        }
        let reflex_at = 8 + 4 * float_count() + 2 + ERROR_FLAGS;
        for flag in reflex {
            bytes[reflex_at + flag] = 1;
        }
        bytes[reflex_at + ERROR_FLAGS] = mode;
        bytes
    }

    #[test]
    fn the_state_is_the_size_franky_sim_and_libfranka_send() {
        // 320 floats, 2 modes, 2 × 41 flags, the mode and the success rate.
        assert_eq!(STATE_BYTES, 8 + 1280 + 2 + 82 + 1 + 4);
        assert_eq!(offset("q"), 8 + 4 * 147);
        assert_eq!(offset("O_F_ext_hat_K"), 8 + 4 * 215);
        assert_eq!(COMMAND_BYTES, 371);
    }

    #[test]
    fn a_state_decodes_its_pose_wrench_mode_and_reflexes() {
        let mut pose = [0f32; 16];
        pose[12..15].copy_from_slice(&[0.5, -0.25, 0.75]);
        let bytes = state_with(
            &[
                ("O_T_EE", &pose),
                ("O_F_ext_hat_K", &[3.0, 0.0, 4.0, 0.1, 0.2, 0.3]),
                ("dq", &[0.0, -0.5, 0.2, 0.0, 0.0, 0.0, 0.1]),
            ],
            4,
            &[7],
        );
        let state = RobotState::decode(&bytes).unwrap();
        assert_eq!(state.message_id, 42);
        assert_eq!(state.position_m, [0.5, -0.25, 0.75]);
        assert_eq!(state.force_n(), 5.0);
        assert_eq!(state.fastest_joint(), 0.5);
        assert_eq!(state.mode, RobotMode::Reflex);
        assert!(state.reflex[7] && state.reflex.iter().filter(|r| **r).count() == 1);
    }

    #[test]
    fn a_short_state_is_refused_with_its_size() {
        let err = RobotState::decode(&[0; 100]).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("a robot state: 100 bytes, {STATE_BYTES} needed")
        );
    }

    #[test]
    fn answers_are_split_off_whole_and_only_whole() {
        let mut stream = request(Command::Move, 7, &[1]);
        stream.extend(request(Command::StopMove, 8, &[0]));
        let cut = stream.split_off(stream.len() - 3);
        let first = take_answer(&mut stream).unwrap().unwrap();
        assert_eq!(
            (first.command, first.command_id, first.status),
            (Command::Move, 7, 1)
        );
        assert_eq!(take_answer(&mut stream).unwrap(), None);
        stream.extend(cut);
        let second = take_answer(&mut stream).unwrap().unwrap();
        assert_eq!((second.command, second.command_id), (Command::StopMove, 8));
        assert!(stream.is_empty());
    }

    #[test]
    fn a_header_smaller_than_itself_is_an_error() {
        let mut stream = request(Command::Move, 1, &[]);
        stream[8..12].copy_from_slice(&4u32.to_le_bytes());
        assert_eq!(take_answer(&mut stream), Err(WireError::BadSize(4)));
    }

    #[test]
    fn requests_carry_their_size_and_payload() {
        let bytes = connect(1, 0x1234);
        assert_eq!(bytes.len(), 16);
        assert_eq!(u32_at(&bytes, 8), 16);
        assert_eq!(&bytes[12..], &[10, 0, 0x34, 0x12]);
        assert_eq!(move_cartesian_velocity(2).len(), 12 + 8 + 48);
        assert_eq!(set_collision_behavior(3, 9.0, [80.0; 7]).len(), 12 + 52 * 8);
    }

    #[test]
    fn the_velocity_command_puts_the_twist_and_the_end_where_the_robot_reads_them() {
        let bytes = velocity_command(9, [0.1, 0.0, -0.2, 0.0, 0.0, 0.0], true);
        assert_eq!(bytes.len(), COMMAND_BYTES);
        let twist_at = 8 + 8 * 30;
        let vz = f64::from_le_bytes(bytes[twist_at + 16..twist_at + 24].try_into().unwrap());
        assert_eq!(vz, -0.2);
        assert_eq!(bytes[8 + 8 * 38 + 1], 1);
    }
}
