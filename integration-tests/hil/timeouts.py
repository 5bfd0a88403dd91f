#!/usr/bin/env python3
"""How long iceoryx2's Python timeouts really take: why plant.py waits for its control
deadline on a timerfd and not on an iceoryx2 timeout (docs/hil.md §4).

    target/hil-venv/bin/python3 integration-tests/hil/timeouts.py

Asks for 100 µs fifty times from Listener.timed_wait and from a WaitSet, with nothing
ever notified, and prints what each took. Uses its own prefix and root path, so it never
touches a running afsmc instance, and removes what it made.
"""

import glob
import os
import shutil
import statistics
import time

import iceoryx2 as iox2

PREFIX, ROOT = "hiltimeouts_", "/tmp/hiltimeouts-iox2/"


def measure(name, wait):
    took = []
    for _ in range(50):
        start = time.monotonic_ns()
        wait()
        took.append((time.monotonic_ns() - start) / 1e3)
    print(f"{name}: median {statistics.median(took):.0f} µs, "
          f"min {min(took):.0f}, max {max(took):.0f} (50 calls)")


def main():
    cfg = iox2.config.default()
    cfg.global_cfg.prefix = iox2.FileName.new(PREFIX)
    cfg.global_cfg.root_path = iox2.Path.new(ROOT)
    node = (iox2.NodeBuilder.new().config(cfg)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc))
    event = node.service_builder(iox2.ServiceName.new("timeouts")).event().open_or_create()
    listener = event.listener_builder().create()
    waitset = (iox2.WaitSetBuilder.new()
               .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
               .create(iox2.ServiceType.Ipc))
    guard = waitset.attach_notification(listener)
    hundred_us = iox2.Duration.from_micros(100)
    measure("Listener.timed_wait(100 µs)", lambda: listener.timed_wait(hundred_us))
    measure("WaitSet.wait_and_process_with_timeout(100 µs)",
            lambda: waitset.wait_and_process_with_timeout(hundred_us))
    del guard
    waitset.delete()
    listener.delete()
    del event, node


if __name__ == "__main__":
    main()
    shutil.rmtree(ROOT, ignore_errors=True)
    for leftover in glob.glob(f"/dev/shm/{PREFIX}*"):
        os.remove(leftover)
