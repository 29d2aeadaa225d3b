"""Kill stress (not part of ``make test``): SIGKILL the controller under a realtime plant, again.

One realtime ``plant_sim`` and one ``reference_generator`` run throughout; each cycle starts a
controller, lets it control for a random 0.2-1 s, SIGKILLs it while the plant is in control
and waits for the plant's watchdog trip (issue #12.5). Measured per kill: the trip's
``watchdog_trip_delay`` (from the last valid command to the trip, in ``plant_state``) against
the README's bound, ``command_timeout`` + 5 ms; and over the whole run the plant's own
``max_tick_gap`` (the longest time between two realtime ticks: a frozen main loop; over
100 ms fails) and the longest gap between two measurements as this process receives them
(which adds this process's own scheduling delays). ``--transport shm`` runs without the
package's UDP-only Fast DDS profile (Fast DDS's default shared-memory + UDP transports), to
compare; ``--latency S`` measures the loop's command latency over both instead. ``--fifo`` runs
the nodes under SCHED_FIFO, the configuration of a real-time drive, in which the plant gets a
core when it needs one (the bound holds only then: it checks once per tick): the plant, which
stands for the drive and its watchdog, at ``chrt -f 30``, the reference generator at
``chrt -f 20`` (as ``ros2 run --prefix``), each controller raised to 20 once it is ready
(:func:`raise_to_fifo` says why). A bare sleeper at the plant's priority runs alongside as the
baseline: the longest gap this machine itself puts between two 1 ms wake-ups. Printed at the
end: each time the plant's longest tick gap grew, with this script's actions just before, to
tell a gap a kill or a start caused from one of the machine's.

    .venv/bin/python benchmarks/kill_stress.py --kills 100
"""

from __future__ import annotations

import argparse
import os
import pathlib
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from emps_control import launching  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from common import FIFO_PREFIX, fifo_allowed, start_node  # noqa: E402,I001

BOUND_MARGIN = 0.005   # s: the README's bound is command_timeout + this
FREEZE = 0.1           # s: a longer gap between measurements counts as a freeze
LONG_GAP = 0.02        # s: a longer tick gap of the plant is put on the timeline
READY = 60.0           # s for a controller to start on a loaded machine
# --fifo: the plant, which stands for the drive and its watchdog, above the nodes' FIFO_PREFIX
PLANT_FIFO_PREFIX = ("chrt", "-f", "30")


# The baseline: a bare sleeper at the plant's priority, woken every 1 ms, for the machine's own
# scheduling gaps (a VM's vCPU descheduled by its host shows here, too). SIGTERM: report; it
# ends by itself when this script is gone (killed by a timeout, say), to hold no core at FIFO.
SLEEPER = """
import os, signal, sys, time
parent = os.getppid()
longest = 0.0
over = 0
def report(*_):
    print(f"sleeper: longest gap {longest * 1e3:.1f} ms, {over} gaps over 10 ms", flush=True)
    sys.exit(0)
signal.signal(signal.SIGTERM, report)
last = time.monotonic()
while os.getppid() == parent:
    time.sleep(0.001)
    now = time.monotonic()
    longest = max(longest, now - last)
    over += now - last > 0.01
    last = now
"""


def raise_to_fifo(pid: int) -> None:
    """Put every thread of a started node under SCHED_FIFO (``chrt -a``), as FIFO_PREFIX would.

    After its start-up rather than from its exec: a Python node spends 1-2 s of CPU importing
    numpy, python-control and rclpy, which under SCHED_FIFO would hold a core against every
    task of its priority. (Whether that caused the plant's long tick gaps of the runs with
    every node under ``chrt -f 20`` from its exec was not separated from the machine's own
    gaps: doc/reliability.md.)
    """
    subprocess.run(["chrt", "-a", "-f", "-p", FIFO_PREFIX[-1], str(pid)], check=True,
                   capture_output=True)


class Observer:
    """A node in this process that keeps the plant's state and the measurement gaps."""

    def __init__(self, domain_id: int):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        from emps_control.nodes.process import client_node
        from emps_control.nodes.qos import reliable_qos

        self.context, self.node, self.executor = client_node("kill_stress", domain_id)
        latched = reliable_qos(10, transient_local=True)
        self.lock = threading.Lock()
        self.state: dict = {}
        self.last_arrival: float | None = None
        self.max_gap = 0.0
        self.freezes: list[float] = []
        self.events: list[tuple[float, str]] = []        # (time, what this script did)
        self.tick_gaps: list[tuple[float, float]] = []   # (plant_state seen, new longest gap)
        self.node.create_subscription(DiagnosticArray, "plant_state", self._on_state, latched)
        self.node.create_subscription(JointState, "measurement", self._on_measurement,
                                      reliable_qos(100))
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:      # close()
            pass

    def _on_state(self, msg) -> None:
        now = time.monotonic()
        with self.lock:
            state = {kv.key: kv.value for kv in msg.status[0].values}
            gap = float(state.get("max_tick_gap", 0.0))
            if gap > max(LONG_GAP, float(self.state.get("max_tick_gap", 0.0))):
                self.tick_gaps.append((now, gap))     # a new longest tick gap, seen now
            self.state = state

    def _on_measurement(self, msg) -> None:
        now = time.monotonic()
        with self.lock:
            if self.last_arrival is not None:
                gap = now - self.last_arrival
                self.max_gap = max(self.max_gap, gap)
                if gap > FREEZE:
                    self.freezes.append(gap)
            self.last_arrival = now

    def note(self, what: str) -> None:
        """Put one of this script's actions on the timeline of the plant's tick gaps."""
        with self.lock:
            self.events.append((time.monotonic(), what))

    def tick_gap_timeline(self) -> list[str]:
        """Each new longest tick gap of the plant with the actions of the 1.5 s before it.

        plant_state comes every 0.5 s, so the gap happened within 0.5 s before it was seen.
        """
        with self.lock:
            gaps, events = list(self.tick_gaps), list(self.events)
        lines = []
        for seen, gap in gaps:
            before = [f"{what} ({seen - t:.2f} s before)" for t, what in events
                      if seen - 1.5 <= t <= seen]
            lines.append(f"{gap * 1e3:6.1f} ms tick gap, seen after: {'; '.join(before) or '-'}")
        return lines

    def plant(self) -> dict:
        """Return the latest plant_state key/values."""
        with self.lock:
            return dict(self.state)

    def wait(self, predicate, timeout: float) -> bool:
        """Wait until ``predicate(plant_state)``; whether it came within ``timeout``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(self.plant()):
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        """Shut the node and its context down."""
        self.context.shutdown()
        self.thread.join(2.0)


def graph_env(domain: int, transport: str) -> dict:
    """Return the graph's environment, also set in this process.

    ``udp``: the package's UDP-only profile; ``shm``: Fast DDS's defaults (shared memory and
    UDP) with discovery on localhost.
    """
    env = launching.ros_env(domain)
    if transport == "shm":
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE")
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    for name in ("FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        os.environ.pop(name, None)
    os.environ.update({k: v for k, v in env.items() if k.startswith(("ROS_", "RMW_", "FAST"))})
    return env


def compare_latency(domain: int, out: pathlib.Path, seconds: float) -> int:
    """Run a realtime loop (reversal, profile restarted) over each transport; print latencies.

    The plant's own command latency histogram (``plant_state``): from publishing a
    measurement to receiving the command that answers it, over ``seconds`` of the loop.
    """
    from emps_control.nodes.latency import LatencyHistogram

    results = {}
    for transport in ("shm", "udp"):
        env = graph_env(domain + (transport == "udp"), transport)
        observer = Observer(domain + (transport == "udp"))
        with launching.node_group(env=env, log_dir=out / transport) as group:
            group.start("plant_sim", launching.ros_args(params={"timing_mode": "realtime"}),
                        name="plant_sim")
            group.start("reference_generator", launching.ros_args(params={
                "profile": "unidirectional", "dwell_after": 0.0}), name="reference_generator")
            group.start("controller", [], name="controller")
            assert observer.wait(lambda s: int(s.get("latency_commands", 0)) > 1000, READY), \
                group.logs()

            def histogram() -> LatencyHistogram:
                state = observer.plant()
                return LatencyHistogram.parse(state["latency_histogram_10us"],
                                              float(state["latency_max"]))

            first = histogram()
            time.sleep(seconds)
            window = histogram().since(first)
            misses = observer.plant()["deadline_misses"]
            group.stop_all()
        observer.close()
        results[transport] = window
        print(f"{transport}: {window.count} commands, latency p50 "
              f"{window.quantile(0.5) * 1e3:.2f} ms, p99 {window.quantile(0.99) * 1e3:.2f} ms"
              f" (deadline misses since start {misses})", flush=True)
    for q in (0.5, 0.99):
        print(f"udp / shm latency p{round(q * 100)}: "
              f"{results['udp'].quantile(q) / results['shm'].quantile(q):.2f}")
    return 0


def main(argv=None) -> int:
    """Run the kills; print the trip delays, the bound, the freezes; exit 1 on a violation."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=100)
    parser.add_argument("--transport", choices=("udp", "shm"), default="udp")
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--fifo", action="store_true",
                        help="run the nodes under SCHED_FIFO (chrt -f 20; root or CAP_SYS_NICE)")
    parser.add_argument("--latency", type=float, default=0.0, metavar="SECONDS",
                        help="instead: the command latency of a realtime loop over shm and udp")
    args = parser.parse_args(argv)
    domain = 100 + os.getpid() % 50 if args.domain_id is None else args.domain_id
    env = graph_env(domain, args.transport)
    out = pathlib.Path(tempfile.mkdtemp(prefix="emps_kill_stress_"))
    if args.latency:
        return compare_latency(domain, out, args.latency)
    if args.fifo and not fifo_allowed():
        print(f"kill_stress: {' '.join(FIFO_PREFIX)} is not permitted here", file=sys.stderr)
        return 2
    prefix = FIFO_PREFIX if args.fifo else ()

    def start(group, executable: str, ros_args: list[str], name: str, prefix=prefix):
        return start_node(group, executable, ros_args, name, prefix)

    observer = Observer(domain)
    sleeper = subprocess.Popen([*(PLANT_FIFO_PREFIX if args.fifo else ()), sys.executable, "-c",
                                SLEEPER], stdout=subprocess.PIPE, text=True)
    delays: list[float] = []
    skipped = 0
    with launching.node_group(env=env, log_dir=out) as group:
        plant = start(group, "plant_sim", launching.ros_args(params={"timing_mode": "realtime"}),
                      "plant_sim", PLANT_FIFO_PREFIX if args.fifo else ())
        start(group, "reference_generator", launching.ros_args(params={"autostart": False}),
              "reference_generator")
        # The plant starts once the first controller has closed the loop.
        assert observer.wait(lambda s: "command_timeout" in s, READY), group.logs()
        timeout = float(observer.plant()["command_timeout"])
        started = time.monotonic()
        for index in range(args.kills):
            observer.note(f"start controller_{index}")
            controller = start(group, "controller", [], f"controller_{index}", ())
            if not controller.wait_for_log(r"\]: ready", READY):
                raise RuntimeError(controller.log_text())
            if args.fifo:
                raise_to_fifo(controller.pid)
            observer.note(f"controller_{index} ready")
            # In control: the watchdog is not tripped, and the clock runs (the first
            # controller closes the loop by answering sample 0 of the start-up handshake).
            in_control = observer.wait(lambda s: s.get("watchdog_tripped") == "false"
                                       and int(s.get("samples", 0)) > 0, 20.0)
            time.sleep(random.uniform(0.2, 1.0))
            state = observer.plant()
            if not in_control or state.get("watchdog_tripped") != "false":
                skipped += 1           # tripped while the controller lived (a late command)
                controller.kill()
                continue
            trips = int(state["watchdog_trips"])
            observer.note(f"kill controller_{index}")
            controller.kill()
            if not observer.wait(lambda s: int(s.get("watchdog_trips", 0)) > trips, 5.0):
                raise RuntimeError(f"no trip after kill {index}:\n{plant.log_text()[-2000:]}")
            delays.append(float(observer.plant()["watchdog_trip_delay"]))
            observer.note(f"trip seen after kill {index}")
            if (index + 1) % 10 == 0:
                print(f"{index + 1} kills, {time.monotonic() - started:.0f} s: trip delay max "
                      f"{max(delays) * 1e3:.2f} ms, longest tick gap of the plant "
                      f"{float(observer.plant().get('max_tick_gap', 'nan')) * 1e3:.1f} ms, "
                      f"longest measurement gap here {observer.max_gap * 1e3:.1f} ms",
                      flush=True)
        alive = plant.running
    bound = timeout + BOUND_MARGIN
    over = [d for d in delays if d > bound]
    ordered = sorted(delays)
    print(f"\ntransport {args.transport}{', SCHED_FIFO' if args.fifo else ''}: {len(delays)} "
          f"kills measured ({skipped} skipped: the plant had tripped while the controller lived)")
    if delays:
        print(f"watchdog trip delay: median {statistics.median(delays) * 1e3:.2f} ms, p99 "
              f"{ordered[int(0.99 * (len(ordered) - 1))] * 1e3:.2f} ms, max "
              f"{ordered[-1] * 1e3:.2f} ms; bound {bound * 1e3:g} ms (command_timeout + "
              f"{BOUND_MARGIN * 1e3:g} ms): {len(over)} over {[round(d * 1e3, 2) for d in over]}")
    else:
        print("no trip measured: every controller was late enough to trip the watchdog itself "
              "(try --fifo on a quieter machine)")
    sleeper.terminate()
    baseline = sleeper.communicate(timeout=10)[0].strip()
    tick_gap = float(observer.plant().get("max_tick_gap", "nan"))
    print(f"longest time between two ticks of the plant (its own measure of a stalled main "
          f"loop): {tick_gap * 1e3:.1f} ms")
    print(f"the machine's own, at the plant's priority: {baseline}")
    print(f"longest gap between measurements here: {observer.max_gap * 1e3:.1f} ms; gaps over "
          f"{FREEZE * 1e3:g} ms: {len(observer.freezes)} "
          f"{[round(g * 1e3) for g in observer.freezes]}; plant alive at the end: {alive}")
    print("the plant's longest tick gap, each time it grew, with this script's actions before:")
    for line in observer.tick_gap_timeline():
        print("  " + line)
    print(f"logs: {out}")
    observer.close()
    return 0 if delays and not over and tick_gap <= FREEZE and alive else 1


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)
    raise SystemExit(main())
