# The rig's Franka FR3: franky-sim's MuJoCo simulator serving libfranka's
# network protocol, coupled to the rig's hair, and made to do what a real
# FR3 does where franky-sim 1.0.4 does not (docs/franka.md, "What
# franky-sim does not model"):
#
# - the external wrench estimate O_F_ext_hat_K (franky-sim sends zeros):
#   the robot's own model-based estimate from its link-side joint torques
#   (see Estimator);
# - the collision reflex (franky-sim acknowledges setCollisionBehavior and
#   ignores it): a motion whose estimated wrench passes an upper threshold
#   is aborted with kReflexAborted, the robot reports Reflex with
#   cartesian_reflex set, and moves again only after
#   automaticErrorRecovery;
# - the communication reflex (franky-sim goes on with the last command for
#   ever): a motion with no command for COMMAND_TIMEOUT_S is aborted with
#   communication_constraints_violation.
#
# The rig runs it as `python -c`, with the hostname as its only argument.
# On stdout: "ready HOST" once the robot's port is bound, then one line per
# step, "p T X Y Z", the simulated time and the TCP's position in the base
# frame (metres). On stdin: "f FX FY FZ", the hair's pull on the brush in
# the base frame (newtons), applied at the TCP from the next step on. It
# ends when stdin closes, so the simulator never outlives the rig.

import os
import sys
import time

# One thread for the numerical libraries: the rig's machine has two cores.
for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(variable, "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from franky_sim import FrankaRobotServer  # noqa: E402
from franky_sim.franka_robot_protocol import (  # noqa: E402
    AutomaticErrorRecoveryCommand,
    AutomaticErrorRecoveryStatus,
    BaseCommand,
    MoveStatus,
    RobotCommand,
    RobotMode,
    SetCollisionBehaviorCommand,
)
from franky_sim.mujoco_simulator import MujocoSimulator  # noqa: E402

# libfranka's franka::Errors, in the order of its 41 flags.
JOINT_REFLEX = 6
CARTESIAN_REFLEX = 7
COMMUNICATION_CONSTRAINTS_VIOLATION = 31
ERROR_FLAGS = 41
# A motion with no command for this long is aborted, as the FR3 aborts
# one whose commands stop arriving.
COMMAND_TIMEOUT_S = 0.02
# Time constant of the wrench estimate's low-pass filter, seconds.
ESTIMATE_TAU_S = 0.005
STEP_S = 0.001
# A simulator this far behind real time stops catching up.
LONGEST_LAG_S = 0.05


class RigRobotServer(FrankaRobotServer):
    """franky-sim's robot server with the FR3's estimate and reflexes."""

    def __init__(self, robot, hostname):
        super().__init__(robot, [hostname])
        self.thresholds = None
        self.reflex = None
        self.last_command_s = None
        self.wrench = np.zeros(6)

    def start_motion(self, controller_mode, motion_generator_mode, motion_id):
        # A new motion's commands are counted from its start.
        self.last_command_s = self.now_s
        super().start_motion(controller_mode, motion_generator_mode, motion_id)

    def _handle_udp_command(self, command_data):
        self.last_command_s = self.now_s
        super()._handle_udp_command(command_data)

    def abort(self, flag, now_s):
        """Ends the motion as a reflex does: Move answered kReflexAborted."""
        motion_id = self.current_motion_id
        self.stop_motion(send_preemption_signal=False)
        BaseCommand.send_response(
            self._tcp_socket, RobotCommand.kMove, motion_id, MoveStatus.kReflexAborted
        )
        self.reset_current_motion_id()
        self.reflex = flag
        wrench = " ".join(f"{w:.2f}" for w in self.wrench)
        print(f"reflex {flag} at {now_s:.3f} s, wrench {wrench}", file=sys.stderr, flush=True)

    def check_reflexes(self, now_s):
        if self.current_motion_id == 0 or self.reflex is not None:
            return
        if self.thresholds is not None and np.any(np.abs(self.wrench) > self.thresholds):
            self.abort(CARTESIAN_REFLEX, now_s)
        elif self.last_command_s is not None and now_s - self.last_command_s > COMMAND_TIMEOUT_S:
            self.abort(COMMUNICATION_CONSTRAINTS_VIOLATION, now_s)

    def _get_state_bytes(self):
        state = self.robot_state
        reflex = [False] * ERROR_FLAGS
        if self.reflex is not None:
            reflex[self.reflex] = True
        state = state.replace(
            O_F_ext_hat_K=tuple(self.wrench),
            K_F_ext_hat_K=tuple(self.wrench),
            reflex_reason=tuple(reflex),
            last_motion_errors=tuple(reflex),
            robot_mode=RobotMode.kReflex if self.reflex is not None else state.robot_mode,
        )
        return state.pack_state()


def collision_behavior(self, server):
    """setCollisionBehavior: the upper nominal force thresholds are kept."""
    server.thresholds = np.array(self.upper_force_thresholds_nominal)
    self.reply(0)


def error_recovery(self, server):
    """automaticErrorRecovery: ends a reflex."""
    server.reflex = None
    self.reply(AutomaticErrorRecoveryStatus.kSuccess)


SetCollisionBehaviorCommand.handle = collision_behavior
AutomaticErrorRecoveryCommand.handle = error_recovery


class Estimator:
    """The FR3's external wrench estimate at the TCP, from its joint torques.

    The FR3 measures its joint torques on the link side, after the gears,
    so that friction does not show in them: the simulated torque sensor is
    the drive's torque less the joint's friction and damping. The estimate
    is the FR3's own: the torque the model needs for the measured motion
    (M(q)·q̈ + c(q, q̇) + g(q), with q̈ the difference of two measured joint
    speeds), less the measured torque, mapped to the TCP through the
    Jacobian's pseudo-inverse, low-pass filtered.
    """

    def __init__(self, robot, model, data, hand):
        self.robot = robot
        self.model = model
        self.data = data
        self.hand = hand
        self.dofs = robot._dof_addrs
        self.mass = np.zeros((model.nv, model.nv))
        self.jacp = np.zeros((3, model.nv))
        self.jacr = np.zeros((3, model.nv))
        self.last_dq = None

    def update(self, tcp, previous):
        data, dofs = self.data, self.dofs
        dq = data.qvel[dofs].copy()
        if self.last_dq is None:
            self.last_dq = dq
        ddq = (dq - self.last_dq) / STEP_S
        self.last_dq = dq
        sensed = self.robot._applied_torques + data.qfrc_constraint[dofs] + data.qfrc_passive[dofs]
        mujoco.mj_fullM(self.model, data, self.mass)
        needed = self.mass[np.ix_(dofs, dofs)] @ ddq + data.qfrc_bias[dofs]
        mujoco.mj_jac(self.model, data, self.jacp, self.jacr, tcp, self.hand)
        jacobian = np.vstack([self.jacp[:, dofs], self.jacr[:, dofs]])
        # What the environment exerts on the robot: J^T F = needed - sensed.
        wrench = np.linalg.pinv(jacobian.T) @ (needed - sensed)
        share = STEP_S / (STEP_S + ESTIMATE_TAU_S)
        return previous + share * (wrench - previous)


def main():
    hostname = sys.argv[1]
    sim = MujocoSimulator()
    sim.init()
    robot = sim.add_robot()
    server = RigRobotServer(robot, hostname)
    server.now_s = 0.0
    server.init()
    sim.start()
    server.process_commands()
    sim.step()
    model, data = sim.model, sim.data
    hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0_hand")
    estimator = Estimator(robot, model, data, hand)
    pull = np.zeros(3)
    os.set_blocking(sys.stdin.fileno(), False)
    pending = b""
    print(f"ready {hostname}", flush=True)
    out = sys.stdout
    tcp = np.array(robot.state.O_T_EE).reshape((4, 4), order="F")[:3, 3]
    due = time.monotonic()
    while True:
        try:
            chunk = os.read(sys.stdin.fileno(), 65536)
            if not chunk:
                return
            pending += chunk
            *lines, pending = pending.split(b"\n")
            for line in lines:
                fields = line.split()
                if len(fields) == 4 and fields[0] == b"f":
                    pull = np.array([float(v) for v in fields[1:]])
        except BlockingIOError:
            pass
        server.now_s += STEP_S
        server.process_commands()
        # The pull acts at the TCP (as the last step left it): the force and
        # its moment about the hand's centre of mass.
        data.xfrc_applied[hand, :3] = pull
        data.xfrc_applied[hand, 3:] = np.cross(tcp - data.xipos[hand], pull)
        sim.step()
        state = robot.state
        tcp = np.array(state.O_T_EE).reshape((4, 4), order="F")[:3, 3]
        server.wrench = estimator.update(tcp, server.wrench)
        server.check_reflexes(server.now_s)
        server.send_state()
        out.write(f"p {server.now_s:.3f} {tcp[0]:.6f} {tcp[1]:.6f} {tcp[2]:.6f}\n")
        out.flush()
        # Real time, 1 kHz; a simulator that fell behind goes on from now.
        due += STEP_S
        late = time.monotonic() - due
        if late < 0:
            time.sleep(-late)
        elif late > LONGEST_LAG_S:
            due = time.monotonic()


if __name__ == "__main__":
    main()
