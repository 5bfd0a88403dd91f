#!/usr/bin/env python3
"""A MuJoCo cart-pole as the plant: the physics engine instead of the paper's equations.

A second reference hardware-in-the-loop plant (docs/hil.md, "A MuJoCo cart-pole"). The
protocol of docs/wire.md is plant.py's, imported unchanged (its messages, ports, run loop,
fallback, actuator limit and command line); only the plant differs: a cart on a slide
joint, a pole on a hinge, the force on the cart as the actuator, integrated by MuJoCo
(PyPI `mujoco`, pinned in mujoco-requirements.txt) with its RK4 integrator in SUBSTEPS
steps per period, the control held over the tick.

    python mujoco_plant.py --config run/config.toml --instance NAME   # as `afsmc run` calls it

The model is built from the run's configuration: plant.model (gravity, pole and cart
masses, half-length), plant.initial-angle-rad and -rate-rad-s, timing.period-ns;
timing.delay-ticks, timing.fallback and plant.actuator-u-max act in plant.py's loop as
for the paper's plant. The angle is the project's x1: the pole's angle from upright (rad),
positive where a positive u (force on the cart, N) accelerates it, as in eqs. (29)-(31).
The pole is a uniform rod of length 2l (inertia m·l²/3 about its centre, as the 4/3 of
eq. (30) assumes), the cart a point mass on a rail: unlimited, or with end stops 1 cm
beyond plant.track-half-length-m; the joints' damping is plant.model's cart and pivot
friction (0 by default), no contact. The cart's x3 is the slide's position turned around
(the project's u is −force). Disturbances, sensor noise and the sensor model are not simulated
here: a configuration that asks for them is refused (exit 2).
"""

import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plant as wire  # noqa: E402  (the protocol: docs/hil.md §2)

try:
    import mujoco
except ImportError as e:  # not in this interpreter: say which environment it needs
    print(f"ERROR mujoco_plant.py: cannot import mujoco ({e}); run it with the interpreter "
          "of a venv made from integration-tests/hil/mujoco-requirements.txt (docs/hil.md)",
          file=sys.stderr)
    sys.exit(1)

# MuJoCo steps per period: its RK4 at T/10 (0.1 ms at 1 kHz), u held over the 10 steps.
SUBSTEPS = 10
SLIDE, HINGE = 0, 1  # qpos / qvel indices of the two joints


def mjcf(model, substep_s, track_half_length_m=0.0):
    """The cart-pole as MJCF. Masses and inertias are given, not derived from the geoms
    (which are only for a viewer and collide with nothing). With a finite track the slide
    joint's range is the track with its end stops 1 cm beyond the ends, so that the run
    ends at the track's end (plant.py's loop, TRACK_END) before the stop holds the cart."""
    m, mc, l, g0 = (model["pole-mass-kg"], model["cart-mass-kg"], model["half-length-m"],
                    model["gravity-m-s2"])
    bc, bp = model.get("cart-friction-n-s-m", 0.0), model.get("pivot-friction-n-m-s", 0.0)
    stop = track_half_length_m + 0.01
    slide_range = (f'limited="true" range="{-stop!r} {stop!r}"'
                   if track_half_length_m > 0 else 'limited="false"')
    rod = m * l * l / 3.0  # a uniform rod of length 2l about its centre
    # The hinge's axis is -y: a positive angle tips the pole towards -x, so a force +x on
    # the cart (u > 0) raises the angle's acceleration, as g(x) > 0 in eq. (31).
    return f"""<mujoco model="afsmc-cartpole">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{substep_s!r}" integrator="RK4" gravity="0 0 {-g0!r}">
    <flag contact="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="cart">
      <joint name="slide" type="slide" axis="1 0 0" damping="{bc!r}" {slide_range}/>
      <inertial pos="0 0 0" mass="{mc!r}" diaginertia="1e-3 1e-3 1e-3"/>
      <geom type="box" size="0.2 0.1 0.05"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 -1 0" damping="{bp!r}"/>
        <inertial pos="0 0 {l!r}" mass="{m!r}" diaginertia="{rod!r} {rod!r} 1e-9"/>
        <geom type="capsule" fromto="0 0 0 0 0 {2 * l!r}" size="0.01"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="force" joint="slide" gear="1"/>
  </actuator>
</mujoco>
"""


def unsupported(config):
    """What this plant does not simulate but the configuration asks for (None: nothing)."""
    p = config["plant"]
    asked = []
    if p.get("disturbance", {}).get("kind", "none") != "none":
        asked.append(f"plant.disturbance.kind = {p['disturbance']['kind']!r}")
    noise = p.get("sensor-noise", {})
    if noise.get("angle-std-rad", 0.0) or noise.get("rate-std-rad-s", 0.0):
        asked.append("plant.sensor-noise")
    sensor = p.get("sensor", {})
    if sensor.get("encoder-counts-per-rev", 0) or not sensor.get("rate-measured", True):
        asked.append("plant.sensor")
    if not asked:
        return None
    return (", ".join(asked) + ": the MuJoCo plant simulates no disturbance, sensor noise "
            "or sensor model; use a scenario without them (nominal, heavy, pole, rig)")


class CartPole:
    """plant.py's plant interface (x1, x2, sample(), advance(u)) on MuJoCo."""

    def __init__(self, plant_cfg, period_ns, seed):
        del seed  # nothing random here
        self.period_ns, self.k = period_ns, 0
        self.model = mujoco.MjModel.from_xml_string(
            mjcf(plant_cfg["model"], period_ns / 1e9 / SUBSTEPS,
                 plant_cfg.get("track-half-length-m", 0.0)))
        self.data = mujoco.MjData(self.model)
        self.probe = mujoco.MjData(self.model)  # for f and g, without touching the run
        self.data.qpos[HINGE] = plant_cfg["initial-angle-rad"]
        self.data.qvel[HINGE] = plant_cfg["initial-rate-rad-s"]
        self.data.qpos[SLIDE] = -plant_cfg.get("initial-cart-position-m", 0.0)
        self.data.qvel[SLIDE] = -plant_cfg.get("initial-cart-velocity-m-s", 0.0)
        mujoco.mj_forward(self.model, self.data)

    @property
    def x1(self):
        return float(self.data.qpos[HINGE])

    @property
    def x2(self):
        return float(self.data.qvel[HINGE])

    @property
    def cart(self):
        """The cart's position x3 (m) and velocity x4 (m/s): the slide joint's, turned
        around. MuJoCo's force pushes the cart +x for u > 0, the project's u is −force
        (docs/control-problem.md, "The cart on its track")."""
        return -float(self.data.qpos[SLIDE]), -float(self.data.qvel[SLIDE])

    def f_and_g(self):
        """The pole's angular acceleration at u = 0 (f) and its gain per newton (g), as
        MuJoCo computes them in this state: the telemetry's f and g columns."""
        p = self.probe
        p.qpos[:], p.qvel[:] = self.data.qpos, self.data.qvel
        p.ctrl[0] = 0.0
        mujoco.mj_forward(self.model, p)
        f = float(p.qacc[HINGE])
        p.ctrl[0] = 1.0
        mujoco.mj_forward(self.model, p)
        return f, float(p.qacc[HINGE]) - f

    def sample(self):
        """The tick's time, measured state (the true one), f, g and d (none)."""
        f, g = self.f_and_g()
        return self.k * self.period_ns / 1e9, (self.x1, self.x2), f, g, 0.0

    def advance(self, u):
        """SUBSTEPS MuJoCo RK4 steps with u held."""
        self.data.ctrl[0] = u
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        # MuJoCo resets a simulation whose state or acceleration went bad (NaN, or beyond
        # 1e10), and zeroes such a control, and only warns: a reset pendulum would look
        # upright again, a zeroed u would not be the u applied, so stop.
        for warning in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                        mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADCTRL):
            if self.data.warning[warning].number > 0:
                raise wire.Failed(f"MuJoCo did not simulate tick {self.k} as asked "
                                  f"({warning.name}, u = {u} N): a control, state or "
                                  "acceleration was NaN or beyond 1e10")
        self.k += 1


if __name__ == "__main__":
    sys.exit(wire.main(make_plant=CartPole, validate=unsupported, program="mujoco_plant.py",
                       description=__doc__.splitlines()[0]))
