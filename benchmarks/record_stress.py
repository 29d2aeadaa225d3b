"""Recording stress (not part of ``make test``; a few cycles run in it): lockstep runs, no gaps.

Each cycle starts plant_sim (lockstep, autostart), reference_generator, controller and recorder
in an isolated ROS graph, lets the loop run for a random 0.2-1.5 s, and ends it in one of two
orders: ``demo`` as ``emps_demo`` does (SIGINT the plant and wait for it, then the recorder's
``~/stop``, then SIGINT the other two) or ``running`` (``~/stop`` while the loop still runs, then
SIGINT all). The bag is then read back with rosbags: every per-sample topic must hold every
sample from 0 to its last (``bag_reader.recorded_samples``), all topics must end within three
samples,
the ``~/stop`` response must report success and ``metadata.yaml``
``emps_recorder.complete: true``. Run two at once for load. With ``--pause-recorder`` the same
holds for a recorder SIGSTOPped mid-run: the loop waits for it, and the plant defers its
latched ``plant_state`` (whose writer keeps one state).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import random
import shutil
import signal
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from common import add_stress_arguments  # noqa: E402,I001
from emps_control import bag_reader, demo_run, launching  # noqa: E402

RUN_TIME = (0.2, 1.5)    # s of loop before the stop, drawn per cycle
STOP_WAIT = 15.0         # s for a service to answer (~/stop drains, up to drain_timeout)
MATCH_MARGIN = 1.0       # s after the recorder found its topics until the plant starts
PERIOD_NS = 1_000_000    # config/plant.yaml sample_period
PER_SAMPLE = ("/measurement", "/ground_truth", "/clock", "/reference", "/command",
              "/controller_state")


class Caller:
    """A node of this process that calls the nodes' Trigger services."""

    def __init__(self, domain_id: int):
        import rclpy

        from emps_control.nodes.process import client_node

        self._rclpy = rclpy
        self.context, self.node, self.executor = client_node("record_stress", domain_id)

    def call(self, service: str) -> tuple[bool, str]:
        """Call ``service``; return (success, message) or (False, why there is no answer)."""
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=STOP_WAIT):
                return False, f"no {service} service"
            future = client.call_async(Trigger.Request())
            self.executor.spin_until_future_complete(future, timeout_sec=STOP_WAIT)
            if not future.done():
                return False, f"no answer from {service} within {STOP_WAIT:g} s"
            return future.result().success, future.result().message
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def cycle(env: dict, client: Caller, out: pathlib.Path, order: str,
          pause: float = 0.0) -> list[str]:
    """One start, run, stop and read-back; return the problems found (empty: complete).

    With ``pause`` the recorder is SIGSTOPped for that long mid-run (the plant's
    ``lockstep_timeout``, how long it waits for acknowledgements, is raised to cover it).
    """
    bag_dir = out / "bag"
    overrides = demo_run.node_overrides("reversal", "injected", str(bag_dir))
    if pause:
        overrides["plant_sim"]["lockstep_timeout"] = 2.0 * pause
    with launching.node_group(env=env, log_dir=out / "logs") as group:
        processes = {name: group.start(name, demo_run.node_arguments(name, overrides[name]),
                                       name=name) for name in demo_run.NODE_NAMES}
        # As emps_demo: start the plant once the recorder records every topic, and a margin
        # later, for the publishers' side of the new subscriptions to match too.
        if not processes["recorder"].wait_for_log("all topics found", 60.0):
            return [f"the recorder did not find its topics:\n{group.logs()[-3000:]}"]
        time.sleep(MATCH_MARGIN)
        if not client.call("/plant_sim/start")[0] \
                or not processes["plant_sim"].wait_for_log("started at", 60.0):
            return [f"the loop did not start:\n{group.logs()[-3000:]}"]
        time.sleep(random.uniform(*RUN_TIME))
        if pause:
            # A recorder that stops taking (here: stopped) must slow the loop, not lose samples.
            processes["recorder"].send_signal(signal.SIGSTOP)
            time.sleep(pause)
            processes["recorder"].send_signal(signal.SIGCONT)
            time.sleep(random.uniform(*RUN_TIME))
        if order == "demo":
            processes["plant_sim"].stop()
        success, message = client.call("/recorder/stop")
        codes = group.stop_all()
    problems = [f"{name} exited {code}" for name, code in codes.items() if code != 0]
    if not (bag_dir / "metadata.yaml").exists():
        stop = [] if success else [f"~/stop: {message}"]
        return stop + problems + ["no metadata.yaml"]
    custom = bag_reader.read_metadata(bag_dir).get("custom_data") or {}
    counts = json.loads(custom.get("emps_recorder.topics", "{}"))
    if custom.get("emps_recorder.complete") != "true":
        problems.append(f"metadata: {custom}")
    if not success:
        problems.insert(0, f"~/stop: {message}")
    samples = bag_reader.recorded_samples(bag_dir, PERIOD_NS, PER_SAMPLE)
    for topic, found in samples.items():
        missing = sorted(set(range(max(found, default=-1) + 1)) - found)
        if missing:
            problems.append(f"{topic}: {len(missing)} sample(s) missing, first {missing[:5]}")
    # The stop cuts all topics at one time, so none lost its tail. Per sample k the plant sends
    # measurement, /clock, ground_truth k; the reference generator the reference stamped k + 1;
    # the controller command, controller_state k, and the plant's measurement k + 1 may go out
    # before controller_state k: a cut leaves the ends at most 3 samples apart (K + 1 .. K - 2).
    ends = {topic: max(found, default=-1) for topic, found in samples.items()}
    if max(ends.values(), default=0) - min(ends.values(), default=0) > 3:
        problems.append(f"the topics end at different samples: {ends}")
    if set(counts) < set(PER_SAMPLE):
        problems.append(f"topics not recorded: {sorted(set(PER_SAMPLE) - set(counts))}")
    return problems


def main(argv=None) -> int:
    """Run the cycles, print progress and the failures; exit 1 if any bag was incomplete."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=50)
    parser.add_argument("--order", choices=("demo", "running"), default="demo")
    parser.add_argument("--pause-recorder", type=float, default=0.0, metavar="S",
                        help="SIGSTOP the recorder for S s mid-run in every cycle")
    add_stress_arguments(parser, "logs and bags")
    args = parser.parse_args(argv)
    out = args.out or pathlib.Path(tempfile.mkdtemp(prefix="emps_record_stress_"))
    env = launching.ros_env(args.domain_id)
    client = Caller(int(env["ROS_DOMAIN_ID"]))
    failures = 0
    started = time.monotonic()
    try:
        for index in range(args.cycles):
            folder = out / f"cycle_{index:04d}"
            problems = cycle(env, client, folder, args.order, args.pause_recorder)
            if problems:
                failures += 1
                print(f"[record_stress] cycle {index}: {'; '.join(problems)[:2000]} "
                      f"(logs and bag in {folder})", flush=True)
            else:
                shutil.rmtree(folder)
            if (index + 1) % 10 == 0:
                print(f"[record_stress] {index + 1}/{args.cycles} cycles, {failures} "
                      f"incomplete, {time.monotonic() - started:.0f} s", file=sys.stderr,
                      flush=True)
    finally:
        client.close()
    print(f"[record_stress] {args.cycles} cycles ({args.order}), {failures} incomplete",
          flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    sys.exit(main())
