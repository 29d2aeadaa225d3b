"""Stop stress (not part of ``make test``): start the four nodes, run the loop, stop; repeat.

Each cycle starts plant_sim (lockstep, autostart), reference_generator, controller and recorder
in an isolated ROS graph, lets the loop run for a random 0.1-1 s, then stops every node with
SIGINT: all at once (``--order together``, the harder case) or as ``emps_demo`` does (plant,
recorder, then the other two; ``--order demo``). A node that is not gone 5 s after its SIGINT
is asked for its stacks (SIGUSR1) and SIGKILLed. Cycles in which a node exits with anything
but 0 keep their logs in ``--out`` and are listed; the others are deleted. Rare shutdown
failures (a middleware deadlock, an abort) show up here at a rate of about one in a few hundred
cycles on a loaded 2-core machine, which no test can afford to wait for.
"""

from __future__ import annotations

import argparse
import pathlib
import random
import shutil
import signal
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from common import add_stress_arguments  # noqa: E402,I001
from emps_control import demo_run, launching  # noqa: E402

STOP_WAIT = 5.0       # s from SIGINT until a node counts as hung
RUN_TIME = (0.1, 1.0)  # s of loop before the stop, drawn per cycle


def stop(processes: dict, order: str) -> dict[str, int]:
    """SIGINT the nodes in ``order``; return each one's exit code (hung ones are SIGKILLed)."""
    if order == "demo":
        waves = [["plant_sim"], ["recorder"], ["controller", "reference_generator"]]
    else:
        waves = [list(processes)]
    codes = {}
    for wave in waves:
        for name in wave:
            processes[name].send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_WAIT
        for name in wave:
            code = processes[name].wait(max(0.01, deadline - time.monotonic()))
            codes[name] = processes[name].stop(timeout=0.1) if code is None else code
    return codes


def cycle(env: dict, out: pathlib.Path, order: str) -> dict[str, int]:
    """One start, run and stop of the four nodes; logs in ``out``."""
    overrides = demo_run.node_overrides("reversal", "injected", str(out / "bag"))
    overrides["plant_sim"]["autostart"] = True
    with launching.node_group(env=env, log_dir=out / "logs") as group:
        processes = {name: group.start(name, demo_run.node_arguments(name, overrides[name]),
                                       name=name) for name in demo_run.NODE_NAMES}
        if not processes["plant_sim"].wait_for_log("started at", 60.0):
            raise RuntimeError(f"the loop did not start:\n{group.logs()[-3000:]}")
        time.sleep(random.uniform(*RUN_TIME))
        return stop(processes, order)


def main(argv=None) -> int:
    """Run the cycles, print progress and the failures; exit 1 if any cycle failed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--order", choices=("together", "demo"), default="together")
    add_stress_arguments(parser, "logs")
    args = parser.parse_args(argv)
    out = args.out or pathlib.Path(tempfile.mkdtemp(prefix="emps_stop_stress_"))
    env = launching.ros_env(args.domain_id)
    failures = []
    started = time.monotonic()
    for index in range(args.cycles):
        folder = out / f"cycle_{index:04d}"
        codes = cycle(env, folder, args.order)
        bad = {name: code for name, code in codes.items() if code != 0}
        if bad:
            failures.append((index, bad, folder))
            print(f"[stop_stress] cycle {index}: {bad}, logs in {folder}", flush=True)
        else:
            shutil.rmtree(folder)
        if (index + 1) % 10 == 0:
            print(f"[stop_stress] {index + 1}/{args.cycles} cycles, {len(failures)} failed, "
                  f"{time.monotonic() - started:.0f} s", file=sys.stderr, flush=True)
    print(f"[stop_stress] {args.cycles} cycles ({args.order}), {len(failures)} with a node "
          f"exiting non-zero", flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
