#!/usr/bin/env python3
"""Open loop: the MuJoCo cart-pole against the paper's equations, same u, same start.

For each u held constant (0 N, then ±1 N, then a 10 Hz square wave of ±2 N), integrates
both plants for 300 ms from x1 = π/60 rad at 1 kHz: mujoco_plant.CartPole (MuJoCo's RK4 at
T/10) and plant.Pendulum (the paper's eqs. (29)-(31), classical RK4 at T, as plant-sim).
Prints one line per case with the largest |Δx1| (rad), |Δx2| (rad/s) and the final x1 of
each, and the largest relative difference of f and g, then `max |dx1| = …` over all
cases; exits 1 if the angles' signs or motions disagree beyond 1e-6 rad.

    target/mujoco-venv/bin/python3 integration-tests/hil/check_mujoco_model.py [masses…]

masses: cart-kg pole-kg half-length-m (default the paper's 1.0 0.1 0.5).
"""

import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import mujoco_plant  # noqa: E402
import plant  # noqa: E402

PERIOD_NS, TICKS = 1_000_000, 300


def config(cart, pole, half):
    return {"model": {"gravity-m-s2": 9.8, "pole-mass-kg": pole, "cart-mass-kg": cart,
                      "half-length-m": half},
            "initial-angle-rad": math.pi / 60, "initial-rate-rad-s": 0.0, "rk4-substeps": 1,
            "disturbance": {"kind": "none"},
            "sensor-noise": {"angle-std-rad": 0.0, "rate-std-rad-s": 0.0}}


def main():
    masses = [float(a) for a in sys.argv[1:]] or [1.0, 0.1, 0.5]
    cases = [("u = 0", lambda k: 0.0), ("u = +1 N", lambda k: 1.0),
             ("u = -1 N", lambda k: -1.0),
             ("u = ±2 N at 10 Hz", lambda k: 2.0 if (k // 50) % 2 == 0 else -2.0)]
    worst = 0.0
    print(f"cart {masses[0]} kg, pole {masses[1]} kg, half-length {masses[2]} m; "
          f"{TICKS} ticks of {PERIOD_NS / 1e6} ms")
    for name, u_of in cases:
        mj = mujoco_plant.CartPole(config(*masses), PERIOD_NS, 0)
        eq = plant.Pendulum(config(*masses), PERIOD_NS, 0)
        dx1 = dx2 = dfg = 0.0
        for k in range(TICKS):
            (f_mj, g_mj), (f_eq, g_eq) = mj.f_and_g(), eq.f_and_g(eq.x1, eq.x2)
            dfg = max(dfg, abs(f_mj - f_eq) / max(abs(f_eq), 1e-300),
                      abs(g_mj - g_eq) / abs(g_eq))
            mj.advance(u_of(k))
            eq.advance(u_of(k))
            dx1, dx2 = max(dx1, abs(mj.x1 - eq.x1)), max(dx2, abs(mj.x2 - eq.x2))
        worst = max(worst, dx1)
        print(f"  {name:<18} max |dx1| {dx1:.3e} rad  max |dx2| {dx2:.3e} rad/s  "
              f"x1(0.3 s) MuJoCo {mj.x1:+.9f} equations {eq.x1:+.9f}  "
              f"max rel. d(f, g) {dfg:.3e}")
    print(f"max |dx1| = {worst:.3e}")
    return 0 if worst < 1e-6 else 1


if __name__ == "__main__":
    sys.exit(main())
