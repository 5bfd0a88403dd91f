#!/usr/bin/env python3
"""A check of plant.py's control bookkeeping, run by integration-tests/tests/hil.rs:

    target/hil-venv/bin/python3 integration-tests/hil/check_scan.py INSTANCE

With `timing.delay-ticks = 1` the plant looks for the answer to k - 1 right after it
published state k, and a fast controller may already have answered k: that answer must be
kept for tick k, not dropped as late (the rule common/src/plant_port.rs follows too). A
controller's publisher in this same process sends the answers; no timing is involved.
"""

import os
import sys

sys.dont_write_bytecode = True  # no __pycache__ in the source tree
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plant  # noqa: E402


def main(instance):
    ports = plant.Ports(instance, 7, 1_000_000)
    controller = ports.control_service.publisher_builder().create()
    try:
        def send(seq, u):
            controller.send_copy(plant.ControlInput(7, seq, 0, 0, u, 0, plant.WIRE_VERSION))

        def take(seq):
            return ports.take_control(seq, 0, [])[0]  # deadline 0: only what has arrived

        send(0, 1.0)
        send(1, 2.0)
        assert take(0) == 1.0
        assert take(1) == 2.0, "the answer to 1, read while looking for 0, was lost"
        assert not any(ports.counts.values()), ports.counts
        # A kept answer whose tick never asks for it is late; a second copy is a duplicate.
        send(3, 3.0)
        send(3, 3.0)
        assert take(2) is None and ports.counts["duplicate"] == 1, ports.counts
        assert take(4) is None and ports.counts["late"] == 1, ports.counts
    finally:
        controller.delete()
        ports.close()
    print("ok")


if __name__ == "__main__":
    main(sys.argv[1])
