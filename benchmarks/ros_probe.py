"""rclpy side processes of the ROS benchmark (each run as its own process by ros_bench.py).

Roles (first argument):

``pong``
    Echo node: each ``measurement`` (sensor_msgs/JointState) is answered at once with a
    ``command`` (JointState, name ``[motor]``, effort ``[velocity[0]]``, the same stamp).
``ping WARMUP DURATION``
    Publishes a ``measurement`` shaped like the plant's, waits for the ``command`` with its
    stamp, publishes the next one; counts round trips over DURATION s after WARMUP s.
``monitor WARMUP DURATION [start]``
    Watches the closed loop of the real nodes through ``plant_state`` only (samples, misses,
    late commands, and the plant's own latency histograms: measurement published -> command
    arrived, on the plant's monotonic clock), so it adds no reader to the loop topics.
    With ``start`` it calls ``/plant_sim/start`` once the reference generator and the
    controller are connected (plant started with ``autostart:=false``). The window of DURATION
    s begins WARMUP s after the first ``plant_state`` that says ``running``.

All loop topics use the nodes' QoS (``nodes.qos``): reliable, volatile, writers keep last
1000, readers 10.
Every role spins on rclpy's ``EventsExecutor`` (rclpy.experimental), as the nodes do by
default; a trailing ``single_threaded`` argument runs it on the ``SingleThreadedExecutor`` of
``rclpy.spin``.
Results are printed as one JSON line on stdout.
"""

from __future__ import annotations

import json
import math
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from emps_control.nodes.qos import LOOP_QOS, LOOP_READ_QOS, STATE_QOS
from emps_control.nodes.stamps import ns_of

NAN = float("nan")
PERIOD_NS = 1_000_000


def _percentile(values, q):
    if not values:
        return None
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, int(math.ceil(q / 100.0 * len(ordered))) - 1))
    return ordered[index]


def _own_peak_rss_mb():
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return None


class Pong(Node):
    """Answer every measurement with a command of the same stamp."""

    def __init__(self):
        super().__init__("bench_pong")
        self._pub = self.create_publisher(JointState, "command", LOOP_QOS)
        self.create_subscription(JointState, "measurement", self._on_measurement,
                                 LOOP_READ_QOS)

    def _on_measurement(self, msg: JointState) -> None:
        command = JointState(name=["motor"], effort=[msg.velocity[0]])
        command.header.stamp = msg.header.stamp
        self._pub.publish(command)


class Ping(Node):
    """Send a measurement, wait for its command, repeat; count round trips."""

    def __init__(self, warmup: float, duration: float):
        super().__init__("bench_ping")
        self._pub = self.create_publisher(JointState, "measurement", LOOP_QOS)
        self.create_subscription(JointState, "command", self._on_command, LOOP_READ_QOS)
        self.warmup, self.duration = warmup, duration
        self.k = 0
        self.sent_at = 0.0
        self.started = None
        self.count = 0
        self.rtts = []
        self.done = False
        self.window = self.cpu = None
        self.timer = self.create_timer(0.05, self._on_timer)

    def _send(self) -> None:
        msg = JointState(name=["motor", "carriage"], position=[NAN, 1.25e-6 * self.k],
                         velocity=[0.001 * self.k, NAN])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.k * PERIOD_NS,
                                                                1_000_000_000)
        self.sent_at = time.perf_counter()
        self._pub.publish(msg)

    def _on_timer(self) -> None:
        connected = (self._pub.get_subscription_count() > 0
                     and self.count_publishers(self.resolve_topic_name("command")) > 0)
        if self.started is None and connected:
            time.sleep(0.5)   # let discovery settle in both directions before the first send
            self.started = time.perf_counter()
            self._send()
        elif self.started is not None and time.perf_counter() - self.sent_at > 1.0:
            self._send()      # lost before the match completed: send again

    def _on_command(self, msg: JointState) -> None:
        if ns_of(msg.header.stamp) != self.k * PERIOD_NS:
            return
        now = time.perf_counter()
        elapsed = now - self.started
        if self.warmup <= elapsed < self.warmup + self.duration:
            if self.count == 0:
                self.window = [time.monotonic(), None]
                self.cpu = [time.process_time(), None]
            self.window[1], self.cpu[1] = time.monotonic(), time.process_time()
            self.count += 1
            self.rtts.append((now - self.sent_at) * 1e3)
        elif elapsed >= self.warmup + self.duration:
            self.done = True
            return
        self.k += 1
        self._send()

    def result(self) -> dict:
        """Round trips/s and round-trip times of the window."""
        return {"roundtrips": self.count, "duration_s": self.duration,
                "roundtrips_per_s": self.count / self.duration,
                "rtt_ms_p50": _percentile(self.rtts, 50), "rtt_ms_p99": _percentile(self.rtts, 99),
                "ping_peak_rss_mb": _own_peak_rss_mb(), "window_monotonic": self.window,
                "ping_cpu_us_per_roundtrip": ((self.cpu[1] - self.cpu[0]) / self.count * 1e6
                                              if self.count > 1 else None)}


def _window_latency(first: dict, last: dict) -> dict | None:
    """Command latency between two plant_state messages: p50, p99, max in ms.

    The plant's histogram is cumulative, so the window's is the difference; percentiles are
    upper bin edges, the maximum that of the highest bin used (the plant's own maximum if
    that is the last bin, which collects >= 10 ms).
    """
    from emps_control.nodes.latency import LatencyHistogram

    def histogram(values: dict) -> LatencyHistogram:
        return LatencyHistogram.parse(values.get("latency_histogram_10us", ""),
                                      float(values.get("latency_max", "nan")))

    window = histogram(last).since(histogram(first))
    if not window.count:
        return None
    return {"commands": window.count, "latency_ms_p50": window.quantile(0.5) * 1e3,
            "latency_ms_p99": window.quantile(0.99) * 1e3,
            "latency_ms_max": window.quantile(1.0) * 1e3,
            "latency_clock": "plant_sim's monotonic clock: measurement published -> command "
                             "arrived, 10 us bins (plant_state latency_histogram_10us)"}


class Monitor(Node):
    """Observe plant_state: samples, misses, late commands and the plant's latency histograms."""

    def __init__(self, warmup: float, duration: float, start: bool):
        super().__init__("bench_monitor")
        self.warmup, self.duration = warmup, duration
        self.created = time.monotonic()
        self.t0 = None            # when the first plant_state saying running=true arrived
        self.states = []          # (wall time since t0, dict of plant_state values)
        self.create_subscription(DiagnosticArray, "plant_state", self._on_state, STATE_QOS)
        self.start_requested = None
        self._start_client = None
        if start:
            self._start_client = self.create_client(Trigger, "/plant_sim/start")
            self._start_timer = self.create_timer(0.1, self._try_start)

    def _try_start(self) -> None:
        """Call the plant's ~/start once reference generator and controller are connected."""
        subscribers = self.count_subscribers(self.resolve_topic_name("measurement"))
        ready = (subscribers >= 2
                 and self.count_publishers(self.resolve_topic_name("reference")) > 0
                 and self.count_publishers(self.resolve_topic_name("command")) > 0
                 and self._start_client.service_is_ready())
        if ready and self.start_requested is None:
            self._start_timer.cancel()
            time.sleep(0.5)       # let the matches settle in every direction
            self.start_requested = time.monotonic() - self.created
            self._start_client.call_async(Trigger.Request())

    def in_window(self) -> bool:
        """Whether now is inside the measurement window."""
        if self.t0 is None:
            return False
        return self.warmup <= time.monotonic() - self.t0 < self.warmup + self.duration

    def finished(self, start_timeout: float = 60.0) -> bool:
        """Whether the window is over (or the plant never started)."""
        if self.t0 is None:
            return time.monotonic() - self.created > start_timeout
        return time.monotonic() - self.t0 >= self.warmup + self.duration

    def _on_state(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if self.t0 is None and values.get("running") == "true":
                self.t0 = now
            if self.t0 is not None:
                self.states.append((now - self.t0, values))

    def _on_measurement(self, msg: JointState, info) -> None:
        stamp = ns_of(msg.header.stamp)
        self.last_meas_stamp = max(self.last_meas_stamp, stamp)
        self.meas_source[stamp] = info.get("source_timestamp") or 0
        self.meas_recv[stamp] = info.get("received_timestamp") or time.time_ns()
        if len(self.meas_source) > 5000:
            for old in sorted(self.meas_source)[:1000]:
                self.meas_source.pop(old, None)
                self.meas_recv.pop(old, None)

    def _on_command(self, msg: JointState, info) -> None:
        stamp = ns_of(msg.header.stamp)
        received = info.get("received_timestamp") or time.time_ns()
        source = self.meas_source.get(stamp)
        if not self.in_window() or source is None:
            return
        if source == 0:
            self.clock_issue = "no DDS source timestamp: used this monitor's reception time"
            source = self.meas_recv[stamp]
        self.commands += 1
        self.latencies.append((received - source) * 1e-6)
        # Late: the plant had already published a newer sample when this command arrived.
        if self.last_meas_stamp > stamp:
            self.late += 1

    def result(self) -> dict:
        """Rates, misses and latencies of the window."""
        window = [(t, v) for t, v in self.states
                  if self.warmup <= t <= self.warmup + self.duration + 0.6]
        out = {"plant_state_messages": len(window),
               "start_requested_after_s": self.start_requested}
        if self.t0 is None:
            out["error"] = "the plant never reported running=true in plant_state"
            return out
        if len(window) >= 2:
            (t_a, first), (t_b, last) = window[0], window[-1]
            out["plant_state_first"], out["plant_state_last"] = first, last

            def delta(key):
                try:
                    return float(last[key]) - float(first[key])
                except (KeyError, ValueError):
                    return None
            samples = delta("samples")
            out["samples"] = samples
            out["wall_s"] = t_b - t_a
            out["window_monotonic"] = [self.t0 + t_a, self.t0 + t_b]
            out["samples_per_s"] = samples / (t_b - t_a) if samples is not None else None
            for key in ("lockstep_misses", "deadline_misses", "late_commands",
                        "invalid_commands"):
                out[key] = delta(key)
            latency = _window_latency(first, last)
            if latency:
                out.update(latency)
        return out


def main(argv=None) -> int:
    """Run one role until its work is done (or SIGINT); print its JSON result."""
    argv = sys.argv[1:] if argv is None else argv
    role = argv[0]
    rclpy.init()
    node = None
    executor = None
    if "single_threaded" in argv[1:]:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
    else:
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    try:
        if role == "pong":
            node = Pong()
            executor.add_node(node)
            while rclpy.ok():     # (EventsExecutor.spin() delivered nothing here, spin_once does)
                executor.spin_once(timeout_sec=0.1)
            return 0
        warmup, duration = float(argv[1]), float(argv[2])
        if role == "ping":
            node = Ping(warmup, duration)
            executor.add_node(node)
            while rclpy.ok() and not node.done:
                executor.spin_once(timeout_sec=0.1)
        else:
            node = Monitor(warmup, duration, "start" in argv[3:])
            executor.add_node(node)
            while rclpy.ok() and not node.finished():
                executor.spin_once(timeout_sec=0.05)
            end = time.monotonic() + 0.6     # the plant_state that closes the window
            while rclpy.ok() and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
        print(json.dumps(node.result()), flush=True)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
