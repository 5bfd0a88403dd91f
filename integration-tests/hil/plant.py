#!/usr/bin/env python3
"""The reference hardware-in-the-loop plant: the inverted pendulum of docs/control-problem.md in Python.

It speaks docs/wire.md over iceoryx2 0.10.0 (PyPI) and replaces `plant-sim` unchanged:
the controller does not know which plant it drives. docs/hil.md §2 walks through it.
Read it top to bottom; each part names the section of docs/wire.md it implements:

  the messages ........... PlantState, ControlInput, PlantTelemetry, PlantStatus (ctypes)
  the deadline timer ..... Deadline (a timerfd beside the control listener)
  services and options ... Ports: open, handshake (missing_peers), publish_state,
                           take_control (the control deadline), telemetry, close
  the pendulum ........... Pendulum (f, g, classical RK4 with u held), Actuation (fallback)
  the clock .............. run(): handshake, then per tick: sleep to the absolute
                           deadline, publish, take the control, apply, telemetry,
                           integrate; a status every second and at exit
  start and stop ......... load(), main(): arguments, signals, exit codes

    python plant.py --config run/config.toml --instance NAME   # as `afsmc run` calls it

The configuration is the run's complete config.toml (`afsmc run` writes it; `afsmc config
print` prints one). Only the standard library and `iceoryx2` are used. A plant for a real
rig keeps everything but Pendulum: sample() reads the sensors, advance(u) drives the
actuator.
"""

import argparse
import ctypes
import gc
import math
import os
import random
import re
import signal
import sys
import time
import tomllib

import iceoryx2 as iox2

# --- docs/wire.md §3: the messages, byte for byte -------------------------------------
WIRE_VERSION = 3
U32, U64, I64, F64 = ctypes.c_uint32, ctypes.c_uint64, ctypes.c_int64, ctypes.c_double


class PlantState(ctypes.Structure):
    """afsmc/PlantState/v3 (§3.1): one per published tick, from the plant."""
    _fields_ = [("epoch", U64), ("seq", U64), ("period_ns", U64), ("publish_ns", U64),
                ("t_s", F64), ("x1_rad", F64), ("x2_rad_s", F64), ("x3_m", F64), ("x4_m_s", F64),
                ("flags", U32), ("wire_version", U32)]

    @staticmethod
    def type_name():
        return "afsmc/PlantState/v3"


class ControlInput(ctypes.Structure):
    """afsmc/ControlInput/v3 (§3.2): the controller's answer to one state."""
    _fields_ = [("epoch", U64), ("seq", U64), ("state_publish_ns", U64), ("publish_ns", U64),
                ("u", F64), ("flags", U32), ("wire_version", U32)]

    @staticmethod
    def type_name():
        return "afsmc/ControlInput/v3"


class PlantTelemetry(ctypes.Structure):
    """afsmc/PlantTelemetry/v3 (§3.4): what only the plant knows, one row per tick."""
    _fields_ = [("epoch", U64), ("seq", U64), ("t_s", F64), ("x1_rad", F64),
                ("x2_rad_s", F64), ("x3_m", F64), ("x4_m_s", F64),
                ("f", F64), ("g", F64), ("d", F64), ("u_applied", F64),
                ("u_received", F64), ("round_trip_ns", U64), ("lateness_ns", I64),
                ("flags", U32), ("wire_version", U32)]

    @staticmethod
    def type_name():
        return "afsmc/PlantTelemetry/v3"


class PlantStatus(ctypes.Structure):
    """afsmc/PlantStatus/v3 (§3.6): the plant's counters, every second and at exit."""
    _fields_ = [("pid", U32), ("wire_version", U32), ("final_status", U32), ("foreign_controls", U32),
                ("epoch", U64), ("ticks", U64), ("deadline_misses", U64),
                ("skipped_ticks", U64), ("duplicate_controls", U64), ("late_controls", U64),
                ("other_epoch_controls", U64), ("safe_state_controls", U64),
                ("wrong_version_controls", U64), ("lost_telemetry", U64),
                ("dropped_states", U64), ("corrupted_states", U64),
                ("warmup_exchanges", U64), ("warmup_answered", U64)]

    @staticmethod
    def type_name():
        return "afsmc/PlantStatus/v3"


# iceoryx2 compares type name, size and alignment; a wrong field would fail here first.
for message, size in [(PlantState, 80), (ControlInput, 48), (PlantTelemetry, 120),
                      (PlantStatus, 128)]:
    assert ctypes.sizeof(message) == size and ctypes.alignment(message) == 8, message

# §4: the flag bits a plant reads (SAFE_STATE) and sets.
SAFE_STATE, REJECTED_STATE, WARMUP_ANSWER = 1 << 0, 1 << 5, 1 << 7
DEADLINE_MISS, CONTROL_REFUSED, FALLEN = 1 << 16, 1 << 17, 1 << 18
LAST_TICK = 1 << 24  # §4: on the state of the run's last tick (§5.8)
CART_POSITION_MEASURED = 1 << 25  # §4, on a state: x3_m holds the cart's position
CART_VELOCITY_MEASURED = 1 << 26  # §4, on a state: x4_m_s holds the cart's velocity
TRACK_END = 1 << 27  # §4: |x3| passed plant.track-half-length-m; the run ends here
SKIPPED_TICK, INJECTED_FAULT, ACTUATOR_LIMITED = 1 << 19, 1 << 20, 1 << 21

# §1–2: the iceoryx2 configuration and the options of every service.
# Per Unix user: the prefix carries the user id, the root is $XDG_RUNTIME_DIR/afsmc-iox2/
# when that is set, else /tmp/afsmc-iox2-<uid>/ (created 0700 here if missing; the Rust
# processes create and check it too).
PREFIX = f"afsmc_{os.geteuid()}_"
ROOT_PATH = (os.path.join(os.environ["XDG_RUNTIME_DIR"], "afsmc-iox2") + "/"
             if os.environ.get("XDG_RUNTIME_DIR") else f"/tmp/afsmc-iox2-{os.geteuid()}/")
# One publisher per service: the plant's state, the controller's control, each status and
# telemetry stream has exactly one, so no second plant or controller can attach.
SAMPLE = {"buffer": 16, "publishers": 1, "subscribers": 4, "safe_overflow": True}
TELEMETRY = {"buffer": 131_072, "publishers": 1, "subscribers": 2, "safe_overflow": False}
EVENT_PORTS = 4

now_ns = time.monotonic_ns  # CLOCK_MONOTONIC, the clock the Rust processes use
LIBC = ctypes.CDLL(None, use_errno=True)


LEVELS = ["trace", "debug", "info", "warn", "error"]
LOG_LEVEL = "info"  # --log-level, set by main()
PROGRAM = "plant.py"  # the name in the log lines, set by main()


def log(level, text):
    """To stderr, which the launcher writes to plant.log."""
    if LEVELS.index(level) >= LEVELS.index(LOG_LEVEL):
        print(f"{level.upper():>5} {PROGRAM}: {text}", file=sys.stderr, flush=True)


class Failed(Exception):
    """The run cannot go on; the message says why (exit code 1)."""


# --- A nanosecond deadline for the WaitSet ---------------------------------------------
# iceoryx2's own timeouts in Python have jiffy or millisecond granularity (a 100 µs
# Listener.timed_wait took 8-12 ms, a WaitSet timeout 1.1 ms: hil/timeouts.py), so the
# control deadline is a timerfd (CLOCK_MONOTONIC, absolute) beside the control listener.
class Deadline:
    class _Itimerspec(ctypes.Structure):
        _fields_ = [("it_interval", ctypes.c_long * 2), ("it_value", ctypes.c_long * 2)]

    def __init__(self):
        # CLOCK_MONOTONIC = 1, TFD_NONBLOCK | TFD_CLOEXEC
        self.fd = LIBC.timerfd_create(1, os.O_NONBLOCK | os.O_CLOEXEC)
        if self.fd < 0:
            raise Failed(f"timerfd_create: {os.strerror(ctypes.get_errno())}")

    def arm(self, deadline_ns):
        self.clear()
        spec = self._Itimerspec((0, 0), (deadline_ns // 10**9, deadline_ns % 10**9))
        LIBC.timerfd_settime(self.fd, 1, ctypes.byref(spec), None)  # TFD_TIMER_ABSTIME

    def clear(self):
        try:
            os.read(self.fd, 8)
        except BlockingIOError:
            pass

    def close(self):
        os.close(self.fd)


# --- The plant's end of the instance's services (§2, §5) -------------------------------
class Ports:
    def __init__(self, instance, epoch, period_ns):
        self.epoch, self.period_ns = epoch, period_ns
        base = f"afsmc/{instance}"
        cfg = iox2.config.default()  # never a file from the working folder
        cfg.global_cfg.prefix = iox2.FileName.new(PREFIX)
        cfg.global_cfg.root_path = iox2.Path.new(ROOT_PATH)
        # iceoryx2 would create a missing root 0750, which the Rust processes refuse: make
        # it this user's alone first (docs/wire.md §1).
        os.makedirs(ROOT_PATH, mode=0o700, exist_ok=True)
        self.node = (iox2.NodeBuilder.new().name(iox2.NodeName.new(f"plant-{instance}"))
                     .config(cfg).signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                     .create(iox2.ServiceType.Ipc))
        self.ports = []  # every port, deleted first at close()
        self.state_service = self.pubsub(f"{base}/state", PlantState, SAMPLE)
        self.state = self.publisher(self.state_service)
        self.state_event = self.event(f"{base}/state/event")
        self.state_notifier = self.keep(self.state_event.notifier_builder().create())
        self.control_service = self.pubsub(f"{base}/control", ControlInput, SAMPLE)
        self.control = self.keep(self.control_service.subscriber_builder()
                                 .buffer_size(SAMPLE["buffer"]).create())
        self.control_event = self.event(f"{base}/control/event")
        self.control_listener = self.keep(self.control_event.listener_builder().create())
        self.telemetry_service = self.pubsub(f"{base}/telemetry/plant", PlantTelemetry, TELEMETRY)
        self.telemetry = self.publisher(self.telemetry_service)
        self.status_service = self.pubsub(f"{base}/status/plant", PlantStatus, SAMPLE)
        self.status = self.publisher(self.status_service)
        self.deadline = Deadline()
        self.waitset = (iox2.WaitSetBuilder.new()
                        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                        .create(iox2.ServiceType.Ipc))
        self.guards = [self.waitset.attach_notification(self.control_listener),
                       self.waitset.attach_notification_fd(
                           iox2.FileDescriptor.non_owning_new(self.deadline.fd))]
        self.answered = None  # the last seq whose control was taken
        self.early = None  # (control, received) answering a later seq than asked, kept
        self.counts = dict(duplicate=0, late=0, other_epoch=0, safe_state=0, wrong_version=0)

    def keep(self, port):
        self.ports.append(port)
        return port

    def pubsub(self, name, payload, opts):
        try:
            return (self.node.service_builder(iox2.ServiceName.new(name))
                    .publish_subscribe(payload).history_size(0)
                    .subscriber_max_buffer_size(opts["buffer"])
                    .max_publishers(opts["publishers"]).max_subscribers(opts["subscribers"])
                    .enable_safe_overflow(opts["safe_overflow"]).open_or_create())
        except iox2.PublishSubscribeOpenOrCreateError as e:
            if "IncompatibleTypes" in str(e):  # §7
                raise Failed(f"layout mismatch on service {name!r}: this process speaks "
                             f"{payload.type_name()} ({ctypes.sizeof(payload)} bytes), the "
                             "service carries another layout; both sides must be built "
                             "with the same wire version") from e
            raise Failed(f"cannot open service {name!r}: {e}") from e

    def event(self, name):
        return (self.node.service_builder(iox2.ServiceName.new(name)).event()
                .max_notifiers(EVENT_PORTS).max_listeners(EVENT_PORTS).open_or_create())

    def publisher(self, service):
        return self.keep(service.publisher_builder()
                         .backpressure_strategy(iox2.BackpressureStrategy.DiscardData).create())

    def missing_peers(self):
        """§5.1: what the plant still waits for before tick 0 (only peers' ports count)."""
        missing = []
        if (self.state_service.dynamic_config.number_of_subscribers == 0
                or self.state_event.dynamic_config.number_of_listeners == 0
                or self.control_service.dynamic_config.number_of_publishers == 0):
            missing.append("the controller (a subscriber and listener on the state, "
                           "a publisher of controls)")
        if self.telemetry_service.dynamic_config.number_of_subscribers == 0:
            missing.append("the launcher's telemetry subscriber")
        return missing

    def publish_state(self, seq, t_s, x1, x2, flags=0, cart=(math.nan, math.nan)):
        """§5.2 step 2: the state (with the cart's x3, x4 where measured), then its
        notification; returns the publish time."""
        published = now_ns()
        self.state.send_copy(PlantState(self.epoch, seq, self.period_ns, published, t_s,
                                        x1, x2, cart[0], cart[1], flags, WIRE_VERSION))
        self.state_notifier.notify()
        return published

    def scan(self, seq):
        """Reads every control that arrived; returns the first answer to seq, if any."""
        found, early, self.early = None, self.early, None
        if early is not None:  # an answer kept from an earlier scan (see below)
            if early[0].seq == seq:
                found = early
            elif early[0].seq > seq:
                self.early = early
            else:
                self.counts["late"] += 1
        while (sample := self.control.receive()) is not None:
            c = ControlInput.from_buffer_copy(sample.payload().contents)
            sample.delete()
            received = now_ns()
            kept = self.early[0].seq if self.early else None
            if c.wire_version != WIRE_VERSION:
                self.counts["wrong_version"] += 1
            elif c.flags & SAFE_STATE:  # §5.8: answers no tick
                self.counts["safe_state"] += 1
            elif c.flags & WARMUP_ANSWER:  # §5.1: answers a warm-up state, not a tick
                pass
            elif c.epoch != self.epoch:
                self.counts["other_epoch"] += 1
            elif c.seq == seq and found is None:
                found = (c, received)
            elif c.seq in (seq, self.answered, kept):
                self.counts["duplicate"] += 1
            elif c.seq > seq and kept is None:
                # With delay-ticks = 1 the answer to k can arrive while the plant looks for
                # k - 1: kept for tick k.
                self.early = (c, received)
            else:
                self.counts["late"] += 1
        return found

    def take_control(self, seq, deadline_ns, stop):
        """§5.2 step 3: the control answering seq by deadline_ns (0: only what is there).
        Returns (u, round_trip_ns), or (None, 0) when it missed."""
        while True:
            self.control_listener.try_wait()  # drain the notifications
            found = self.scan(seq)
            if found is not None:
                control, received = found
                if deadline_ns and received > deadline_ns:
                    self.counts["late"] += 1
                    return None, 0
                self.answered = seq
                if control.flags & REJECTED_STATE:  # §5.2: no control for this tick
                    return None, 0
                return control.u, received - control.state_publish_ns
            now = now_ns()
            if now >= deadline_ns or stop:
                return None, 0
            self.deadline.arm(deadline_ns)
            # At most 100 ms per wait so that a signal is seen in lockstep's long waits.
            self.waitset.wait_and_process_with_timeout(
                iox2.Duration.from_nanos(min(deadline_ns - now, 100_000_000)))

    def publish_telemetry(self, row, wait, wait_limit_ns, stop):
        """§6: one row per tick; in lockstep wait while the launcher's buffer is full."""
        start = now_ns()
        while True:
            if self.telemetry.send_copy(row) > 0:
                return True
            if (not wait or stop or now_ns() - start > wait_limit_ns
                    or self.telemetry_service.dynamic_config.number_of_subscribers == 0):
                return False
            time.sleep(50e-6)

    def close(self):
        """Deletes every iceoryx2 object now: at interpreter exit they would not be
        dropped, leaving a dead node and its shared memory, as after a crash."""
        self.guards.clear()
        self.waitset.delete()
        for port in reversed(self.ports):
            port.delete()
        self.deadline.close()
        node = self.node
        self.__dict__.clear()  # the ports and services: dropped here, before the node
        del node
        gc.collect()


def apply_realtime(rt):
    """[realtime] as plant-sim applies it (common/src/realtime.rs); says what it could not."""
    LIBC.prctl(29, ctypes.c_ulong(1))  # PR_SET_TIMERSLACK: 1 ns, no batching of wake-ups
    try:
        if rt["pin-cpu"]:  # on the controller's CPU: a wake-up there costs ~10 µs, not ~74
            os.sched_setaffinity(0, {rt["cpu"]})
        if rt["fifo-priority"] > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt["fifo-priority"]))
    except OSError as e:
        log("warn", f"[realtime] not applied: {e}; running with the normal policy, unpinned")
    if rt["mlockall"] and LIBC.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
        log("warn", f"cannot lock memory (realtime.mlockall): {os.strerror(ctypes.get_errno())}")


# --- The pendulum (docs/control-problem.md, eqs. 29–31) and its integrator -----------------------------
class Pendulum:
    def __init__(self, plant, period_ns, seed):
        m = plant["model"]
        self.g0, self.m = m["gravity-m-s2"], m["pole-mass-kg"]
        self.mc, self.l = m["cart-mass-kg"], m["half-length-m"]
        self.x1, self.x2 = plant["initial-angle-rad"], plant["initial-rate-rad-s"]
        # The cart (x3 m, x4 m/s) on a frictionless track, integrated in the same stages.
        self.x3 = plant.get("initial-cart-position-m", 0.0)
        self.x4 = plant.get("initial-cart-velocity-m-s", 0.0)
        if m.get("cart-friction-n-s-m", 0.0) or m.get("pivot-friction-n-m-s", 0.0):
            raise Failed("this reference plant simulates no friction "
                         "(plant.model.cart-friction-n-s-m, pivot-friction-n-m-s): use plant-sim")
        self.k, self.period_ns, self.substeps = 0, period_ns, plant["rk4-substeps"]
        self.dist = plant["disturbance"]
        self.noise = plant["sensor-noise"]
        # Random draws come from Python's generator, seeded: reproducible, but not the
        # same numbers as plant-sim's ChaCha8 (the noise scenarios differ in their draws).
        self.rng = random.Random(seed)
        self.noise_value = 0.0
        if self.dist["kind"] == "noise":
            self.noise_pole = math.exp(-2 * math.pi * self.dist["cutoff-hz"] * period_ns / 1e9)

    def f_and_g(self, x1, x2):
        """Eqs. (30)–(31)."""
        return self.f_and_g_of(math.sin(x1), math.cos(x1), x2)

    def f_and_g_of(self, sin, cos, x2):
        """Eqs. (30)–(31) from sin x1 and cos x1."""
        total = self.mc + self.m
        s = self.l * (4.0 / 3.0 - self.m * cos * cos / total)
        f = (self.g0 * sin - self.m * self.l * x2 * x2 * cos * sin / total) / s
        return f, (cos / total) / s

    def cart_acceleration(self, sin, cos, x2, a2, x4, u):
        """x4' = (−u + m·l·(x2²·sin x1 − x2'·cos x1) − bc·x4)/(mc + m), bc = 0."""
        total = self.mc + self.m
        ml = self.m * self.l
        return (-u + ml * (x2 * x2 * sin - a2 * cos) - 0.0 * x4) / total

    @property
    def cart(self):
        return self.x3, self.x4

    def d(self, t):
        kind = self.dist["kind"]
        if kind == "sine":
            return self.dist["amplitude"] * math.sin(self.dist["angular-frequency-rad-s"] * t)
        if kind == "step":
            return self.dist["amplitude"] if t >= self.dist["start-s"] else 0.0
        return self.noise_value if kind == "noise" else 0.0

    def sample(self):
        """The tick's true state, measured state, f, g and d; draws its random values."""
        t = self.k * self.period_ns / 1e9
        if self.dist["kind"] == "noise":
            a = self.noise_pole
            self.noise_value = (a * self.noise_value
                                + math.sqrt(1 - a * a) * self.dist["std"] * self.rng.gauss())
        x1m, x2m = self.x1, self.x2
        if self.noise["angle-std-rad"] or self.noise["rate-std-rad-s"]:
            x1m += self.noise["angle-std-rad"] * self.rng.gauss()
            x2m += self.noise["rate-std-rad-s"] * self.rng.gauss()
        f, g = self.f_and_g(self.x1, self.x2)
        return t, (x1m, x2m), f, g, self.d(t)

    def advance(self, u):
        """x over [kT, (k+1)T] with u held: classical RK4 in `rk4-substeps` steps."""
        def rate(sin, cos, x2, t):
            f, g = self.f_and_g_of(sin, cos, x2)
            return x2, f + g * u + self.d(t)

        h = self.period_ns / 1e9 / self.substeps
        t0, x1, x2 = self.k * self.period_ns / 1e9, self.x1, self.x2
        x3, x4 = self.x3, self.x4
        cart = self.cart_acceleration
        for i in range(self.substeps):
            t = t0 + i * h
            sin, cos = math.sin(x1), math.cos(x1)
            # The later stages' sin and cos by angle addition from the first's, as
            # plant-sim takes them (docs/control-problem.md): the same bits.
            def near(at):
                return sin_cos_near(sin, cos, x1, at)
            a1, b1 = rate(sin, cos, x2, t)
            c1 = cart(sin, cos, x2, b1, x4, u)
            s2, r2, v2 = x1 + a1 * (h / 2), x2 + b1 * (h / 2), x4 + c1 * (h / 2)
            sc2 = near(s2)
            a2, b2 = rate(*sc2, r2, t + h / 2)
            c2 = cart(*sc2, r2, b2, v2, u)
            s3, r3, v3 = x1 + a2 * (h / 2), x2 + b2 * (h / 2), x4 + c2 * (h / 2)
            sc3 = near(s3)
            a3, b3 = rate(*sc3, r3, t + h / 2)
            c3 = cart(*sc3, r3, b3, v3, u)
            s4, r4, v4 = x1 + a3 * h, x2 + b3 * h, x4 + c3 * h
            sc4 = near(s4)
            a4, b4 = rate(*sc4, r4, t + h)
            c4 = cart(*sc4, r4, b4, v4, u)
            x1 += (a1 + a2 * 2 + a3 * 2 + a4) * (h / 6)
            x2 += (b1 + b2 * 2 + b3 * 2 + b4) * (h / 6)
            x3 += (x4 + v2 * 2 + v3 * 2 + v4) * (h / 6)
            x4 += (c1 + c2 * 2 + c3 * 2 + c4) * (h / 6)
        self.x1, self.x2, self.k = x1, x2, self.k + 1
        self.x3, self.x4 = x3, x4


NEAR_MAX_RAD = 1.0 / 64.0


def sin_cos_near(sin_a, cos_a, a, at):
    """sin and cos of `at` from those of `a` for |at − a| ≤ 1/64 rad, by angle addition with
    sin δ and cos δ − 1 from their Taylor series (plant-sim's operations, in its order);
    farther, the library's."""
    delta = at - a
    if not abs(delta) <= NEAR_MAX_RAD:
        return math.sin(at), math.cos(at)
    d2 = delta * delta
    sin_d = delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))))
    cos_d_minus_1 = -d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0))))
    return (sin_a + (sin_a * cos_d_minus_1 + cos_a * sin_d),
            cos_a + (cos_a * cos_d_minus_1 - sin_a * sin_d))


class Actuation:
    """timing.delay-ticks, timing.fallback and plant.actuator-u-max: the u integrated over
    each tick."""

    def __init__(self, delay_ticks, fallback, u_max=0.0):
        self.delay, self.fallback = delay_ticks, fallback
        self.u_max = u_max if u_max > 0 else math.inf
        self.last, self.pending = 0.0, None

    def limit(self, u, flags):
        """The plant's own actuator limit, after the fallback (as plant-sim): (u, flags)."""
        if abs(u) > self.u_max:
            return max(-self.u_max, min(self.u_max, u)), flags | ACTUATOR_LIMITED
        return u, flags

    def apply(self, k, answer):
        if self.delay == 0:
            return self.apply_due(answer)
        due = 0.0 if k == 0 else self.pending
        self.pending = answer
        return self.apply_due(due)

    def apply_due(self, due):
        """Returns (u, flags): the fallback (hold or zero) when due is missing or not finite."""
        flags = 0
        if due is None or not math.isfinite(due):
            flags = DEADLINE_MISS if due is None else CONTROL_REFUSED
            due = self.last if self.fallback == "hold" else 0.0
        self.last = due
        return due, flags


# --- The run ---------------------------------------------------------------------------
def run(config, instance, stop, make_plant=None):
    """The whole protocol; make_plant(plant_cfg, period_ns, seed) is the plant (Pendulum by
    default): anything with x1, x2, sample() and advance(u) as Pendulum has."""
    run_cfg, timing, plant_cfg = config["run"], config["timing"], config["plant"]
    faults = config["faults"]
    period_ns = timing["period-ns"]
    lockstep = run_cfg["mode"] == "lockstep"
    ticks = math.floor(run_cfg["duration-s"] * 1e9 / period_ns + 0.5)
    lockstep_timeout_ns = timing["lockstep-timeout-ms"] * 1_000_000
    fallen_angle = config["limits"]["fallen-angle-rad"]
    # The track's end (0: unlimited) and which of the cart's values the sensors give.
    track_end = config["plant"].get("track-half-length-m", 0.0)
    sensor = config["plant"].get("sensor", {})
    epoch = (time.time_ns() ^ (os.getpid() << 48)) & (2**64 - 1)  # §5.6: new at every start

    ports = Ports(instance, epoch, period_ns)
    apply_realtime(config["realtime"])
    try:
        log("info", f"instance {instance}, epoch {epoch}, {run_cfg['mode']}: "
                    "waiting for the controller and the telemetry subscriber")
        start = now_ns()
        while missing := ports.missing_peers():  # §5.1, before tick 0
            waited_ms = (now_ns() - start) // 1_000_000
            if stop:
                return
            if waited_ms >= timing["startup-timeout-ms"]:
                raise Failed(f"no tick published: after {waited_ms} ms still waiting for "
                             + " and ".join(missing))
            ports.take_control(0, now_ns() + 1_000_000, stop)  # 1 ms, on the tick's code path

        plant = (make_plant or Pendulum)(plant_cfg, period_ns, run_cfg["seed"])
        actuation = Actuation(timing["delay-ticks"], timing["fallback"],
                              plant_cfg.get("actuator-u-max", 0.0))
        n = dict(misses=0, skipped=0, lost_telemetry=0, dropped=0, corrupted=0)

        def every(key, k):
            return faults[key] > 0 and k > 0 and k % faults[key] == 0

        def status(k, final):
            c = ports.counts
            ports.status.send_copy(PlantStatus(
                os.getpid(), WIRE_VERSION, int(final), 0, epoch, k, n["misses"], n["skipped"],
                c["duplicate"], c["late"], c["other_epoch"], c["safe_state"],
                c["wrong_version"], n["lost_telemetry"], n["dropped"], n["corrupted"], 0, 0))

        def telemetry(k, t, f, g, d, u, answer, rtt, lateness, flags, wait):
            x3, x4 = getattr(plant, "cart", (math.nan, math.nan))
            row = PlantTelemetry(epoch, k, t, plant.x1, plant.x2, x3, x4, f, g, d, u,
                                 math.nan if answer is None else answer, rtt, lateness,
                                 flags, WIRE_VERSION)
            if not ports.publish_telemetry(row, wait, lockstep_timeout_ns, stop):
                n["lost_telemetry"] += 1

        log("info", f"running {ticks} ticks")
        next_status_ns, t_start, k = 0, now_ns() + 2 * period_ns, 0
        while k <= ticks and not stop:
            if now_ns() >= next_status_ns:
                next_status_ns = now_ns() + 1_000_000_000
                status(k, False)
            lateness = 0
            if not lockstep:  # §5.2 step 1: sleep to the absolute deadline
                deadline = t_start + k * period_ns
                while (left := deadline - now_ns()) > 0 and not stop:
                    time.sleep(left / 1e9)
                lateness = now_ns() - deadline
                if timing["missed-tick-policy"] == "skip":  # §5.4
                    while k < ticks and t_start + (k + 1) * period_ns <= deadline + lateness:
                        t, _, f, g, d = plant.sample()
                        u, skip_flags = actuation.limit(*actuation.apply_due(None))
                        n["misses"] += 1
                        n["skipped"] += 1
                        telemetry(k, t, f, g, d, u, None, 0, 0,
                                  skip_flags | DEADLINE_MISS | SKIPPED_TICK, False)
                        plant.advance(u)
                        k += 1
            stalled = k == faults["stall-plant-at-tick"] and faults["stall-plant-ms"] > 0
            if stalled:
                time.sleep(faults["stall-plant-ms"] / 1e3)
            t, (x1m, x2m), f, g, d = plant.sample()
            dropped, corrupted = every("drop-state-every", k), every("nan-state-every", k)
            n["dropped"] += dropped
            n["corrupted"] += corrupted
            answer, rtt = None, 0
            if not dropped:  # §5.2 steps 2–3
                # §5.8: the last tick (N, or the pendulum has fallen) is announced on its state.
                x3, x4 = getattr(plant, "cart", (math.nan, math.nan))
                off_end = bool(track_end) and not abs(x3) <= track_end
                last = k == ticks or not abs(plant.x1) <= fallen_angle or off_end
                cart_bits = ((CART_POSITION_MEASURED if sensor.get("cart-position-measured", True) else 0)
                             | (CART_VELOCITY_MEASURED if sensor.get("cart-velocity-measured", True) else 0)
                             if not math.isnan(x3) else 0)
                published = ports.publish_state(
                    k, t, math.nan if corrupted else x1m, x2m,
                    (LAST_TICK if last else 0) | cart_bits,
                    (x3 if cart_bits & CART_POSITION_MEASURED else math.nan,
                     x4 if cart_bits & CART_VELOCITY_MEASURED else math.nan))
                if lockstep:
                    answer, rtt = ports.take_control(k, published + lockstep_timeout_ns, stop)
                elif timing["delay-ticks"] == 0:
                    answer, rtt = ports.take_control(
                        k, published + timing["control-deadline-ns"], stop)
            if not lockstep and timing["delay-ticks"] == 1:  # §5.3
                due = 0.0 if k == 0 else ports.take_control(k - 1, 0, stop)[0]
                u, flags = actuation.apply_due(due)
            else:
                u, flags = actuation.apply(k, answer)  # §5.2 step 4
            u, flags = actuation.limit(u, flags)
            n["misses"] += bool(flags & DEADLINE_MISS)
            fallen = not abs(plant.x1) <= fallen_angle
            x3 = getattr(plant, "cart", (math.nan, math.nan))[0]
            off_track = bool(track_end) and not fallen and not abs(x3) <= track_end
            flags |= (INJECTED_FAULT if dropped or corrupted or stalled else 0)
            flags |= (FALLEN if fallen else 0) | (TRACK_END if off_track else 0)
            telemetry(k, t, f, g, d, u, answer, rtt, lateness, flags, lockstep)  # step 5
            if fallen:
                log("error", f"the pendulum fell at tick {k}: |x1| = {abs(plant.x1)} rad "
                             "passed limits.fallen-angle-rad")
                k += 1  # tick k ran: k + 1 ticks
                break
            if off_track:
                log("error", f"the cart reached the end of its track at tick {k}: |x3| = "
                             f"{abs(x3)} m passed plant.track-half-length-m")
                k += 1
                break
            if k < ticks:
                plant.advance(u)  # step 6
            k += 1
        status(k, True)
        log("info", f"finished: {k} ticks, {n['misses']} deadline misses, "
                    f"{n['skipped']} skipped, {n['lost_telemetry']} telemetry rows lost")
    finally:
        ports.close()


def load(path):
    """The run's complete configuration; exits 2 naming what is missing."""
    try:
        with open(path, "rb") as f:
            config = tomllib.load(f)
        for table, key in [("run", "mode"), ("run", "duration-s"), ("timing", "period-ns"),
                           ("plant", "model"), ("limits", "fallen-angle-rad"),
                           ("faults", "drop-state-every")]:
            config[table][key]  # noqa: B018 (a KeyError names the key)
    except (OSError, tomllib.TOMLDecodeError, KeyError) as e:
        log("error", f"cannot use the configuration {path}: {e!r}; pass the run's complete "
                     "config.toml (afsmc run writes it, `afsmc config print` prints one)")
        sys.exit(2)
    if config["run"]["mode"] not in ("lockstep", "realtime"):
        log("error", f"run.mode = {config['run']['mode']!r}: use lockstep or realtime")
        sys.exit(2)
    return config


def main(make_plant=None, validate=None, program="plant.py", description=None):
    """The command line, signals and exit codes; make_plant as in run(), validate(config)
    returns what this plant cannot do with the configuration (exit 2), or nothing."""
    global LOG_LEVEL, PROGRAM
    PROGRAM = program
    parser = argparse.ArgumentParser(description=description or __doc__.splitlines()[0])
    parser.add_argument("--config", default=os.environ.get("AFSMC_CONFIG"),
                        help="the run's config.toml (default: $AFSMC_CONFIG)")
    parser.add_argument("--instance", default=os.environ.get("AFSMC_INSTANCE"),
                        help="the services are afsmc/<instance>/… (default: $AFSMC_INSTANCE)")
    parser.add_argument("--log-level", default=os.environ.get("AFSMC_LOG_LEVEL", "info"),
                        choices=LEVELS, help="default: $AFSMC_LOG_LEVEL, else info")
    args = parser.parse_args()
    if not args.config or not args.instance:
        parser.error("--config and --instance are required (or AFSMC_CONFIG, AFSMC_INSTANCE)")
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,48}", args.instance):
        parser.error(f"instance name {args.instance!r}: use 1 to 48 characters from "
                     "a-z, A-Z, 0-9, '-' and '_'")
    LOG_LEVEL = args.log_level
    config = load(args.config)
    if validate is not None and (problem := validate(config)):
        log("error", f"cannot use the configuration {args.config}: {problem}")
        sys.exit(2)
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)

    stop = []  # the signal that asked us to stop; a list so handlers can set it
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda number, _frame: stop.append(number))
    try:
        run(config, args.instance, stop, make_plant)
    except (Failed, iox2.PublishSubscribeOpenOrCreateError, iox2.EventOpenOrCreateError) as e:
        log("error", str(e))
        return 1
    if stop:
        log("info", "stopped by a signal")
        return 128 + stop[0]  # as a shell reports it, like plant-sim
    return 0


if __name__ == "__main__":
    sys.exit(main())
