"""An example controller for the ehb_hil rig: linear state feedback, Kalman observer, flat feedforward.

Written against the rig's topic contract alone (docs/controller.md of ehb_hil), with the standard
library, rclpy and message packages only. The README next to it gives the law, the observer, the
parameters and how to run it.
"""

import math
import signal
import sys
from collections import deque

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

NAN = float("nan")
# The rig's QoS: a reliable writer drops its oldest unacknowledged sample when the history is full.
RIG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
INPUTS = {"hall": ("/ehb/sensors/hall", JointState), "rod": ("/ehb/sensors/push_rod", JointState),
          "ref": ("/ehb/reference", JointTrajectory)}

# The parameters and their defaults (SI). nominal.*: the model, ehb_hil's defaults (9-19 % off the plant,
# on purpose); observer.*: the sensors, named as ehb_hil's so the campaign's params file sets them;
# state_feedback.*: this law's own, a namespace out of reach of ehb_hil's controller settings there.
PARAMETERS = {
    "clock_mode": "lockstep", "control_rate": 1000.0, "sensor_timeout": 0.005, "wait_for_recorder": False,
    "nominal.J_l": 0.47, "nominal.J_m": 0.25, "nominal.C_l": 0.14, "nominal.C_m": 0.10, "nominal.k_d": 0.30,
    "nominal.beta_l": 0.068, "nominal.beta_r": 0.056, "nominal.gear_ratio": 20.0,
    "observer.hall_pole_pairs": 4, "observer.push_rod_lead": 0.005, "observer.push_rod_span": 0.01,
    "observer.push_rod_bits": 12, "observer.push_rod_noise_std": 2.0e-6,
    "state_feedback.pole": 25.0, "state_feedback.dead_zone_width": 0.05,
    "state_feedback.load_accel_noise": 1.0, "state_feedback.motor_accel_noise": 10.0,
    "state_feedback.disturbance_drift": 1000.0, "state_feedback.torque_limit": 5000.0,
    "state_feedback.feedback_limit": 1500.0}


# ----------------------------------------------------------------------------- the observer's design
# Matrices are lists of rows; only the design at start-up multiplies them.
def mat_mul(a, b):
    cols = list(zip(*b))
    return [[sum(x * y for x, y in zip(row, col)) for col in cols] for row in a]


def mat_add(a, b, scale=1.0):
    return [[x + scale * y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]


def discretise(a, dt, terms=20):
    """exp(A·dt) and S = ∫₀^dt exp(A·τ) dτ (s) for a state matrix A (1/s): b held over dt (s) adds S·b."""
    eye = [[float(i == j) for j in range(len(a))] for i in range(len(a))]
    term, s = eye, eye  # (A·dt)^k / k! and Σ (A·dt)^k / (k+1)!
    for k in range(1, terms):
        term = [[x * dt / k for x in row] for row in mat_mul(term, a)]
        s = mat_add(s, term, 1.0 / (k + 1))
    s = [[x * dt for x in row] for row in s]
    return mat_add(eye, mat_mul(a, s)), s


def kalman_gain(ad, c, q, r, iterations=200_000, tol=1e-12):
    """Steady-state gain L (n × 2) of x̂ += L·(y − c·x̂) for the state matrix ad, process noise q per
    period and the variances r of two measurements, by iterating the Riccati equation."""
    p, ct, adt = q, list(zip(*c)), list(zip(*ad))
    for _ in range(iterations):
        pct = mat_mul(p, ct)
        (s00, s01), (s10, s11) = mat_mul(c, pct)  # S = C·P·Cᵀ + R, inverted below
        s00, s11 = s00 + r[0], s11 + r[1]
        det = s00 * s11 - s01 * s10
        gain = mat_mul(pct, [[s11 / det, -s01 / det], [-s10 / det, s00 / det]])
        p_post = mat_add(p, mat_mul(gain, mat_mul(c, p)), -1.0)
        p_next = mat_add(mat_mul(ad, mat_mul(p_post, adt)), q)
        change = max(abs(x - y) for rn, rp in zip(p_next, p) for x, y in zip(rn, rp))
        p = p_next
        if change <= tol * max(abs(x) for row in p for x in row):
            break
    return gain


# ----------------------------------------------------------------------------- the controller, without ROS
class StateFeedback:
    """Observer and control law, one :meth:`step` per control period; no ROS in here.

    Parameters
    ----------
    nominal : dict
        J_l, J_m (kg·m²), C_l, C_m (N·m·s/rad), k_d (N·m/rad), beta_l, beta_r (rad), gear_ratio.
    dt, pole, dead_zone_width, torque_limit, feedback_limit : float
        Control period (s); the four closed-loop poles at −pole (rad/s); width of the smoothed
        dead-zone inverse in the feedforward (N·m of mesh torque); bounds on |u| and on |u − u_ff| (N·m).
    load_accel_noise, motor_accel_noise, disturbance_drift : float
        The observer's process noise: unmodelled load and motor accelerations (rad/s²), drift of d (rad/s³).
    hall_resolution, push_rod_resolution, push_rod_noise : float
        Hall step (motor rad), push-rod step and noise std (load rad).
    """

    def __init__(self, nominal, dt, *, pole=25.0, dead_zone_width=0.05, load_accel_noise=1.0,
                 motor_accel_noise=10.0, disturbance_drift=1000.0, torque_limit=5000.0,
                 feedback_limit=1500.0, hall_resolution=2 * math.pi / 24, push_rod_resolution=3.07e-3, push_rod_noise=2.5e-3):
        j_l, j_m, c_l, c_m, k, i = (nominal[name] for name in ("J_l", "J_m", "C_l", "C_m", "k_d", "gear_ratio"))
        self.j_l, self.j_m, self.c_l, self.c_m, self.k, self.i = j_l, j_m, c_l, c_m, k, i
        self.beta_l, self.beta_r = nominal["beta_l"], nominal["beta_r"]
        self.width, self.torque_limit, self.feedback_limit = dead_zone_width, torque_limit, feedback_limit
        # docs/model.md (eq. 6) in contact: x2' = a1·x3 − a2·x1 − a3·x2 + (i/J_l)·Δd,
        # x4' = b1·x1 − b2·x3 − b3·x4 + b4·u − Δd/J_m + d, with Δd = D − k_d·θ the dead zone's part.
        a1, a2, a3 = i * k / j_l, i * i * k / j_l, c_l / j_l
        b1, b2, b3, b4 = i * k / j_m, k / j_m, c_m / j_m, 1.0 / j_m
        self.a = (a1, a2, a3, b1, b2, b3, b4)

        # Observer of z = (x1, x2, x3, x4, d, x1 one period earlier); u and Δd are held over a period.
        ad5, s5 = discretise([[0.0, 1.0, 0.0, 0.0, 0.0], [-a2, -a3, a1, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0, 0.0],
                              [b1, 0.0, -b2, -b3, 1.0], [0.0, 0.0, 0.0, 0.0, 0.0]], dt)
        self.ad = [row + [0.0] for row in ad5] + [[1.0, 0, 0, 0, 0, 0]]
        self.bu = [row[3] * b4 for row in s5] + [0.0]
        self.bdz = [row[1] * i / j_l - row[3] / j_m for row in s5] + [0.0]
        c = [[0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 1]]  # the Hall reads x3, the push rod x1 a period late
        q = [[0.0] * 6 for _ in range(6)]
        q[1][1], q[3][3], q[4][4] = load_accel_noise ** 2 * dt, motor_accel_noise ** 2 * dt, disturbance_drift ** 2 * dt
        r = (hall_resolution ** 2 / 12, push_rod_resolution ** 2 / 12 + push_rod_noise ** 2)
        self.gain = kalman_gain(self.ad, c, q, r)

        # Law: in the load error e = x1 − x_ref,1 the contact model is a chain of four integrators (x1
        # is flat); e'''' = −k0·e − k1·e' − k2·e'' − k3·e''' puts all four poles at −pole.
        self.kp = (pole ** 4, 4 * pole ** 3, 6 * pole ** 2, 4 * pole)
        self.reset()

    def reset(self):
        """Back to rest: no estimate, no torque held."""
        self.z, self.u_prev, self.started = [0.0] * 6, 0.0, False

    def predict(self, u):
        """Advance the estimate over one period with the torque u (N·m) held, the dead zone included.
        d̂ is mostly the model's error on u: with u = 0 it is held, and left out of the prediction."""
        z, d = self.z, self.z[4]
        if u == 0.0:
            z = z[:4] + [0.0] + z[5:]
        dz = -self.k * min(max(z[2] - self.i * z[0], -self.beta_l), self.beta_r)
        self.z = [sum(a * x for a, x in zip(row, z)) + bu * u + bd * dz
                  for row, bu, bd in zip(self.ad, self.bu, self.bdz)]
        if u == 0.0:
            self.z[4] = d

    def observe(self, hall, x1_rod, torques=None):
        """Predict over the periods since the last sample with the torques held in them (default: one
        period of the last torque), then correct with the Hall motor angle and push-rod load angle (rad;
        None if missing)."""
        if self.started:
            torques = (self.u_prev,) if torques is None else torques
            for u in torques:
                self.predict(u)
            e_hall = hall - self.z[2] if hall is not None else 0.0  # a missing measurement: zero innovation
            e_rod = x1_rod - self.z[5] if x1_rod is not None else 0.0
            d = self.z[4]
            self.z = [x + (l_hall * e_hall + l_rod * e_rod) for x, (l_hall, l_rod) in zip(self.z, self.gain)]
            if torques and torques[-1] == 0.0:
                self.z[4] = d  # no torque applied: nothing to learn d̂ from
        elif hall is not None or x1_rod is not None:
            # Start at rest without twist, as the Hall sector centre is up to 0.13 rad off.
            x1 = x1_rod if x1_rod is not None else hall / self.i
            self.z, self.started = [x1, 0.0, self.i * x1, 0.0, 0.0, x1], True

    def reference_state(self, xd):
        """Feedforward: ((x1, x2, x3, x4) (rad, rad/s), u_ff (N·m)) for xd = x_d … x_d'''' (rad … rad/s⁴)."""
        p0, p1, p2, p3, p4 = xd
        i, k, w = self.i, self.k, self.width
        # The mesh torque the load needs, and its two derivatives.
        m0 = (self.j_l * p2 + self.c_l * p1) / i
        m1 = (self.j_l * p3 + self.c_l * p2) / i
        m2 = (self.j_l * p4 + self.c_l * p3) / i
        # The twist that transmits it: D/k_d plus the dead zone's offset, which jumps from −β_l to +β_r
        # where D changes sign. A sharp jump would ask for an impulse of torque; a tanh spreads it.
        half, mid = 0.5 * (self.beta_l + self.beta_r), 0.5 * (self.beta_r - self.beta_l)
        th = math.tanh(m0 / w)
        f0 = mid + half * th
        f1 = half * (1 - th * th) / w                 # d offset / dD
        f2 = -2 * half * th * (1 - th * th) / w ** 2  # d² offset / dD²
        t0 = m0 / k + f0
        t1 = (1 / k + f1) * m1
        t2 = (1 / k + f1) * m2 + f2 * m1 * m1
        x3, x4, x4_dot = i * p0 + t0, i * p1 + t1, i * p2 + t2
        return (p0, p1, x3, x4), self.j_m * x4_dot + self.c_m * x4 + m0

    def control(self, xd):
        """The torque (N·m) for the current estimate and the reference xd (as :meth:`reference_state`)."""
        a1, a2, a3, b1, b2, b3, b4 = self.a
        x_ref, u_ff = self.reference_state(xd)
        e1, e2, e3, e4 = (x - r for x, r in zip(self.z, x_ref))
        # e'' and e''' of the contact model, and e'''' without the torque.
        d2 = a1 * e3 - a2 * e1 - a3 * e2
        d3 = a1 * e4 - a2 * e2 - a3 * d2
        d4_free = a1 * (b1 * e1 - b2 * e3 - b3 * e4) - a2 * d2 - a3 * d3
        k0, k1, k2, k3 = self.kp
        # The last term cancels d̂, the motor acceleration the model misses. The correction is bounded:
        # after a stall the estimate can be far off, and a large correction then only feeds the error.
        u_fb = -(k0 * e1 + k1 * e2 + k2 * d2 + k3 * d3 + d4_free) / (a1 * b4) - self.j_m * self.z[4]
        return u_ff + min(max(u_fb, -self.feedback_limit), self.feedback_limit)

    def step(self, hall, x1_rod, xd, torques=None):
        """Observe (as :meth:`observe`), then the torque (N·m) to hold until the next; 0 if xd is None."""
        self.observe(hall, x1_rod, torques)
        u = self.control(xd) if xd is not None else 0.0
        if not math.isfinite(u) or not all(math.isfinite(x) for x in self.z):
            self.reset()  # never send a non-finite torque; start the estimate afresh
            u = 0.0
        # After a stall of the machine the estimate can be far off: tens of kN·m (the tests need 1-3).
        u = min(max(u, -self.torque_limit), self.torque_limit)
        self.u_prev = u
        return u


# ----------------------------------------------------------------------------- the ROS node
def stamp_ns(msg):
    """A message's header stamp (integer ns: stamps are compared for equality)."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def finite(values, bound):
    return all(math.isfinite(v) and abs(v) <= bound for v in values)


class StateFeedbackNode(Node):
    """ROS 2 node ``controller``: :class:`StateFeedback` between the rig's sensors and its motor."""

    def __init__(self):
        super().__init__("controller")
        p = {name: self.declare_parameter(name, default).value for name, default in PARAMETERS.items()}
        if p["clock_mode"] not in ("lockstep", "realtime"):
            raise ValueError(f"clock_mode must be lockstep or realtime, got {p['clock_mode']!r}")
        if not all(value > 0 for name, value in p.items() if name not in ("clock_mode", "wait_for_recorder")):
            raise ValueError("nominal.*, observer.*, state_feedback.*, control_rate and sensor_timeout must be > 0")
        self.realtime = p["clock_mode"] == "realtime"
        self.dt = 1.0 / p["control_rate"]
        self.timeout_ns = round(p["sensor_timeout"] * 1e9)
        self.wait_for_recorder = p["wait_for_recorder"] and not self.realtime
        self.lead = p["observer.push_rod_lead"]
        to_angle = 2 * math.pi / self.lead  # push-rod m -> load rad
        nominal = {name.split(".")[1]: float(v) for name, v in p.items() if name.startswith("nominal.")}
        own = {name.split(".")[1]: v for name, v in p.items() if name.startswith("state_feedback.")}
        self.law = StateFeedback(
            nominal, self.dt, **own,
            hall_resolution=2 * math.pi / (6 * p["observer.hall_pole_pairs"]),
            push_rod_resolution=p["observer.push_rod_span"] / (2 ** p["observer.push_rod_bits"] - 1) * to_angle,
            push_rod_noise=p["observer.push_rod_noise_std"] * to_angle)

        self.command_pub = self.create_publisher(JointState, "/ehb/command", RIG_QOS)
        self.state_pub = self.create_publisher(JointState, "/ehb/controller/state", RIG_QOS)
        # raw=True: a message that does not decode must not raise in the executor.
        for kind, (topic, msg_type) in INPUTS.items():
            self.create_subscription(msg_type, topic, lambda raw, k=kind: self.on_input(k, raw), RIG_QOS, raw=True)
        if not self.realtime:
            self.create_subscription(DiagnosticArray, "/ehb/faults", self.on_faults, RIG_QOS)

        self.latest = {kind: (None, -1) for kind in INPUTS}  # realtime: (value, stamp), value None once used
        self.good_ns = dict.fromkeys(INPUTS, -1)  # the time of the latest good sample (watchdog)
        self.samples = {}                      # lockstep: stamp -> {input: value or None}
        self.answered_ns, self.command = -1, None  # lockstep: the latest sample answered, its command
        self.sample_ns, self.sent = None, deque(maxlen=16)  # realtime: the latest sample used, (ns, u) sent
        if self.realtime:
            self.create_timer(self.dt, self.on_tick)
        self.get_logger().info(f"{p['clock_mode']} state-feedback controller at {p['control_rate']:g} Hz, "
                               f"poles at -{p['state_feedback.pole']:g} rad/s")

    def decode(self, kind, raw):
        """(stamp ns, value): the motor angle (rad), the load angle (rad) or (x_d, ..., x_d''''); value None
        if unusable, both None if the message does not decode."""
        try:
            msg = deserialize_message(raw, INPUTS[kind][1])
        except Exception:
            return None, None
        ns = stamp_ns(msg)
        if kind == "ref":
            ok = list(msg.joint_names) == ["driven_gear"] and len(msg.points) == 1
            p = msg.points[0] if ok else None
            xd = [*p.positions[:1], *p.velocities[:1], *p.accelerations[:1], *p.effort[:2]] if ok else []
            return ns, tuple(xd) if len(xd) == 5 and finite(xd, 1e16) else None  # the rig's bound on x_d''''
        name, bound = ("drive_gear", 1e4) if kind == "hall" else ("push_rod", 1.0)
        if list(msg.name[:1]) != [name] or not msg.position or not finite(msg.position[:1], bound):
            return ns, None
        return ns, msg.position[0] if kind == "hall" else msg.position[0] * 2 * math.pi / self.lead

    def on_input(self, kind, raw):
        """A Hall, push-rod or reference message: the latest (realtime) or filed under its stamp (lockstep)."""
        ns, value = self.decode(kind, raw)
        if ns is None:
            return
        if self.realtime:
            if value is not None and ns > self.latest[kind][1]:
                self.latest[kind] = (value, ns)
        elif ns <= self.answered_ns:
            # A resend of the sample answered last: the plant did not get our command, send it again.
            if ns == self.answered_ns and kind == "hall" and self.command is not None:
                self.publish(self.command_pub, self.command)
        elif self.answered_ns < 0 or ns <= self.answered_ns + self.timeout_ns + 2 * round(self.dt * 1e9):
            # (A stamp implausibly far ahead would hold every later sample back.)
            self.samples.setdefault(ns, {})[kind] = value
            self.try_answer(ns)

    def on_faults(self, msg):
        """Lockstep: a sensor sample the plant declares dropped is not waited for."""
        ns = stamp_ns(msg)
        for status in msg.status:
            kind = {"ehb_hil/fault/hall_dropout": "hall", "ehb_hil/fault/push_rod_dropout": "rod"}.get(status.name)
            if kind is not None and status.message == "active" and ns > self.answered_ns:
                self.samples.setdefault(ns, {}).setdefault(kind, None)
                self.try_answer(ns)

    def try_answer(self, ns):
        """Lockstep: compute sample ``ns`` once its three inputs are there (or declared dropped)."""
        sample = self.samples[ns]
        if len(sample) < 3:
            return
        if self.wait_for_recorder and not any(
                info.node_name == "recorder" for info in self.get_subscriptions_info_by_topic("/ehb/command")):
            return  # the plant resends this sample every 50 ms: we try again then
        self.wait_for_recorder = False
        self.samples = {s: v for s, v in self.samples.items() if s > ns}
        self.answered_ns = ns
        self.command = self.cycle(ns, sample)

    def on_tick(self):
        """Realtime: one cycle on the latest samples, stamped with the node clock."""
        now = self.get_clock().now().nanoseconds
        values = {kind: value if now - ns <= self.timeout_ns else None for kind, (value, ns) in self.latest.items()}
        new = [ns for kind, (value, ns) in self.latest.items() if kind != "ref" and value is not None]
        torques = []  # no new sample: the estimate stays at the latest one's time
        if new:
            # The observer steps on the plant's samples, not on our ticks: from the sample used last to
            # this one, each period with the torque the plant held (our latest command for 5 ms, then
            # 0 N·m). At most 10 periods: the rig's plant steps no further at one tick after a stall.
            dt_ns, sample = round(self.dt * 1e9), max(new)
            n = 1 if self.sample_ns is None else min(max(round((sample - self.sample_ns) / dt_ns), 1), 10)
            for t in range(sample - n * dt_ns, sample, dt_ns):
                sent = [(ns, u) for ns, u in self.sent if ns <= t]
                torques.append(sent[-1][1] if sent and t - sent[-1][0] < 5_000_000 else 0.0)
            self.sample_ns = sample
        for kind in ("hall", "rod"):  # a sensor sample corrects the observer once, not at every tick
            self.latest[kind] = (None, self.latest[kind][1])
        self.sent.append((now, self.cycle(now, values, torques).effort[0]))

    def cycle(self, ns, values, torques=None):
        """Observer, law and watchdog at time ``ns`` (the sample's stamp or the node clock) on the inputs
        ``values`` (None if missing); publish and return the command stamped ``ns``."""
        self.good_ns.update({kind: ns for kind, value in values.items() if value is not None})
        # The watchdog: no torque on data older than sensor_timeout; the observer runs on.
        stale = any(ns - good > self.timeout_ns for good in self.good_ns.values())
        xd = values["ref"]
        u = self.law.step(values["hall"], values["rod"], None if stale else xd, torques)
        z = self.law.z
        # NaN where unused, never empty: rclpy writes an empty float64 array that strict bag readers reject.
        command = JointState(name=["motor"], position=[NAN], velocity=[NAN], effort=[u])
        state = JointState(name=["x1_hat", "x2_hat", "x3_hat", "x4_hat", "d_hat", "z1"],
                           position=[*z[:5], z[0] - xd[0] if xd is not None else NAN],
                           velocity=[NAN] * 6, effort=[NAN] * 6)
        command.header.stamp = state.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        self.publish(self.command_pub, command)
        self.publish(self.state_pub, state)
        return command

    def publish(self, publisher, msg):
        try:
            publisher.publish(msg)
        except Exception:
            if self.context.ok():
                raise  # not a publish after SIGINT/SIGTERM has shut the context down


def main(args=None):
    """Run the node until SIGINT or SIGTERM; exit status 2 on a bad parameter."""
    # The EventsExecutor: the default one's overhead per callback made the node fall behind four events
    # per ms on a loaded machine. rclpy's SIGINT/SIGTERM handling shuts the context down under it, and it
    # never returns (rclpy 7.1, Jazzy): the signals only set a flag, checked between spins of ≤ 0.1 s.
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = StateFeedbackNode()
    except (ValueError, TypeError, ParameterException) as exc:
        print(f"state_feedback: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
