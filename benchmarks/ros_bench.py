"""ROS benchmark: bare rclpy ping-pong, lockstep and realtime loop of the three nodes, peak RSS.

Run alone with ``.venv/bin/python benchmarks/ros_bench.py`` (prints JSON) or through ``run.py``.
Every process runs in its own process group in an isolated graph (``ROS_DOMAIN_ID`` 150 + pid
% 50, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, Fast DDS) and is stopped in ``finally``.
The helper processes are ``ros_probe.py`` roles (pong, ping, monitor).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import (  # noqa: E402,I001
    FIFO_PREFIX, ROOT, VENV_BIN, cpu_seconds, fifo_allowed, log, peak_rss_mb, print_json,
    ros_bench_env, start_node)
from emps_control import launching  # noqa: E402
import recorder_bench  # noqa: E402

PROBE = Path(__file__).resolve().parent / "ros_probe.py"
PYTHON = sys.executable
NODES = ("plant_sim", "reference_generator", "controller")
NODE_MODULES = {"plant_sim": ROOT / "emps_control" / "nodes" / "plant_node.py",
                "reference_generator": ROOT / "emps_control" / "nodes" / "reference_node.py",
                "controller": ROOT / "emps_control" / "nodes" / "controller_node.py"}


def _start(group: launching.NodeGroup, command: list[str], name: str) -> launching.NodeProcess:
    """Start ``command`` in ``group``, its output in ``<log_dir>/<name>.log``."""
    return group.start(command[0], command[1:], name=name)


def _json_line(text: str):
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                continue
    return None


def _wait(proc: launching.NodeProcess, timeout: float, watch=None) -> bool:
    """Wait for ``proc`` to exit; meanwhile append (monotonic, {name: CPU s}) of ``watch``."""
    deadline = time.monotonic() + timeout
    while proc.running:
        if time.monotonic() > deadline:
            return False
        if watch is not None:
            watch[1].append((time.monotonic(),
                             {name: cpu_seconds(p.pid) for name, p in watch[0].items()}))
        time.sleep(0.2)
    return True


def _cpu_in_window(series, window):
    """CPU seconds each process used between the samples nearest the window's ends."""
    if not series or not window:
        return None
    start = min(series, key=lambda row: abs(row[0] - window[0]))
    end = min(series, key=lambda row: abs(row[0] - window[1]))
    if end[0] <= start[0]:
        return None
    return {name: (end[1][name] - start[1][name]) / (end[0] - start[0])
            for name in start[1] if start[1][name] is not None and end[1].get(name) is not None}


def _wait_for_log(proc: launching.NodeProcess, text: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while text not in proc.log_text():
        if time.monotonic() > deadline or not proc.running:
            return False
        time.sleep(0.1)
    return True


def _recording(bag: Path) -> dict:
    """Messages and lost samples per topic of a recorder's finalised bag (its own report)."""
    from emps_control.bag_reader import read_metadata

    try:
        custom = read_metadata(bag).get("custom_data") or {}
    except OSError as exc:
        return {"error": f"no finalised bag: {exc}"}
    topics = json.loads(custom.get("emps_recorder.topics", "{}"))
    return {"complete": custom.get("emps_recorder.complete") == "true",
            "messages": sum(t["messages"] for t in topics.values()),
            "lost": sum(t["lost"] for t in topics.values()), "topics": topics}


def nodes_missing() -> str | None:
    """Why the node graph cannot be benchmarked (None if the executables and modules exist)."""
    missing = [name for name in NODES if not (VENV_BIN / name).is_file()]
    missing += [str(path.relative_to(ROOT)) for path in NODE_MODULES.values()
                if not path.is_file()]
    return f"missing: {', '.join(missing)}" if missing else None


def pingpong(env: dict, logs: Path, warmup: float = 2.0, duration: float = 10.0,
             executor: str = "events", prefix=()) -> dict:
    """Measure (a): round trips/s of two bare rclpy processes with the loop's types and QoS."""
    extra = [executor]
    tag = f"{executor}{'_fifo' if prefix else ''}"
    with launching.node_group(env=env, log_dir=logs) as group:
        pong = _start(group, [*prefix, PYTHON, str(PROBE), "pong", *extra], f"pong_{tag}")
        ping = _start(group, [*prefix, PYTHON, str(PROBE), "ping", str(warmup), str(duration),
                              *extra], f"ping_{tag}")
        series = []
        finished = _wait(ping, warmup + duration + 60.0, ({"pong": pong}, series))
        rss = {"pong": peak_rss_mb(pong.pid)}
        result = _json_line(ping.log_text())
        if not finished or result is None:
            return {"error": "ping did not finish", "log": ping.log_text()[-2000:]}
        ping.stop()
        result["peak_rss_mb"] = rss
        cpu = _cpu_in_window(series, result.get("window_monotonic"))
        if cpu and result.get("roundtrips_per_s"):
            result["pong_cpu_us_per_roundtrip"] = cpu["pong"] / result["roundtrips_per_s"] * 1e6
        return result


def node_loop(env: dict, logs: Path, mode: str, warmup: float, duration: float,
              plant_params=(), tag: str | None = None, executor: str = "events",
              prefix=(), record: bool = False) -> dict:
    """Measure (b)/(c): the three nodes closed in ``mode``, via the monitor and plant_state.

    Every node and the monitor spin on ``executor`` (the nodes' ``executor`` parameter); each
    node's command line starts with ``prefix`` (as ``ros2 run --prefix``, e.g. ``chrt -f 20``).
    With ``record`` a ``recorder`` (config/recorder.yaml's topics) records the run; the loop
    starts once it records every topic, and its bag's counts and losses are in ``recording``.
    """
    tag = f"{tag or mode}_"
    with launching.node_group(env=env, log_dir=logs) as group:
        started = {}
        common = ["--ros-args", "-p", f"executor:={executor}"]
        plant_args = [*common, "-p", f"timing_mode:={mode}", "-p", "autostart:=false"]
        for param in plant_params:
            plant_args += ["-p", param]
        nodes = [("plant_sim", plant_args), ("reference_generator", common),
                 ("controller", common)]
        bag = logs / f"{tag}bag"
        if record:
            nodes.append(("recorder", [*common, "-p", f"output_dir:={bag}"]))
        for name, args in nodes:    # the recorder is no real-time process: never prefixed
            started[name] = start_node(group, name, args, f"{tag}{name}",
                                       prefix if name != "recorder" else ())
        if record and not _wait_for_log(started["recorder"], "all topics found", 60.0):
            return {"error": "the recorder did not find its topics",
                    "log": started["recorder"].log_text()[-1500:]}
        monitor_args = ["monitor", str(warmup), str(duration), "start", executor]
        monitor = _start(group, [PYTHON, str(PROBE), *monitor_args], f"{tag}monitor")
        series = []
        finished = _wait(monitor, warmup + duration + 90.0, (started, series))
        rss = {name: peak_rss_mb(proc.pid) for name, proc in started.items()}
        alive = {name: proc.running for name, proc in started.items()}
        result = _json_line(monitor.log_text()) if finished else None
        codes = {}
        for name, proc in started.items():
            codes[name] = proc.stop(timeout=15.0)   # the recorder drains first
        out = {"peak_rss_mb": rss, "alive_at_end": alive, "exit_codes": codes,
               "logs": str(logs)}
        if record:
            out["recording"] = _recording(bag)
        if result is None or "error" in result:
            out["error"] = (result or {}).get("error", "monitor did not finish")
            out["node_log_tails"] = {n: p.log_text()[-1500:] for n, p in started.items()}
            return out
        out.update(result)
        cpu = _cpu_in_window(series, result.get("window_monotonic"))
        if cpu and result.get("samples_per_s"):
            out["cpu_share"] = cpu     # CPU s per wall s of each node in the window
            out["cpu_us_per_sample"] = {name: share / result["samples_per_s"] * 1e6
                                        for name, share in cpu.items()}
        return out


def run_ros(pingpong_s: float = 10.0, lockstep_s: float = 10.0, realtime_s: float = 30.0) -> dict:
    """All ROS figures (see README); node figures are None with a reason if the nodes fail.

    The headline figures use rclpy's EventsExecutor everywhere (the nodes' default); the
    ``*_single_threaded`` phases repeat them with ``rclpy.spin``'s SingleThreadedExecutor to
    show what the executor is worth, the ``*_fifo`` phases with every process under
    SCHED_FIFO (``chrt -f 20``), the configuration of a real-time drive.
    """
    env = ros_bench_env()
    logs = Path(tempfile.mkdtemp(prefix="emps_bench_ros_"))
    log(f"ros: domain {env['ROS_DOMAIN_ID']}, logs in {logs}")
    out: dict = {"ros_domain_id": int(env["ROS_DOMAIN_ID"])}
    fifo = fifo_allowed()
    variants = [("events", "", ()), ("single_threaded", "_single_threaded", ())]
    if fifo:
        variants.append(("events", "_fifo", FIFO_PREFIX))
    else:
        for phase in ("pingpong_fifo", "lockstep_fifo", "realtime_fifo"):
            out[phase] = {"error": f"{' '.join(FIFO_PREFIX)} is not permitted here"}
    for executor, suffix, prefix in variants:
        log(f"ros: (a{suffix}) rclpy ping-pong on {executor}"
            f"{' under ' + ' '.join(prefix) if prefix else ''}, {pingpong_s:g} s")
        out[f"pingpong{suffix}"] = pingpong(env, logs, duration=pingpong_s, executor=executor,
                                            prefix=prefix)
        log(f"  {out[f'pingpong{suffix}'].get('roundtrips_per_s')} round trips/s")
    reason = nodes_missing()
    if reason:
        out["lockstep"] = out["realtime"] = {"error": reason}
        return out
    for executor, suffix, prefix in variants:
        log(f"ros: (b{suffix}) lockstep loop of the three nodes on {executor}"
            f"{' under ' + ' '.join(prefix) if prefix else ''}, {lockstep_s:g} s")
        out[f"lockstep{suffix}"] = node_loop(env, logs, "lockstep", 2.0, lockstep_s,
                                             tag=f"lockstep{suffix}", executor=executor,
                                             prefix=prefix)
        log(f"  {out[f'lockstep{suffix}'].get('samples_per_s')} samples/s "
            f"{out[f'lockstep{suffix}'].get('error', '')}")
        if not suffix:
            # With a recorder: what the flow control (a recorder holds the writers) costs.
            log(f"ros: (b_recorded) the same with the recorder, {lockstep_s:g} s")
            out["lockstep_recorded"] = node_loop(env, logs, "lockstep", 2.0, lockstep_s,
                                                 tag="lockstep_recorded", executor=executor,
                                                 record=True)
            rec = out["lockstep_recorded"]
            log(f"  {rec.get('samples_per_s')} samples/s, recording "
                f"{rec.get('recording', {}).get('messages')} messages, "
                f"{rec.get('recording', {}).get('lost')} lost {rec.get('error', '')}")
    short = min(realtime_s, 10.0)
    phases = [("events", "", realtime_s, ()),
              ("single_threaded", "_single_threaded", short, ())]
    if fifo:
        phases.append(("events", "_fifo", realtime_s, FIFO_PREFIX))
    for executor, suffix, seconds, prefix in phases:
        log(f"ros: (c{suffix}) realtime loop at 1 kHz on {executor}"
            f"{' under ' + ' '.join(prefix) if prefix else ''}, {seconds:g} s")
        out[f"realtime{suffix}"] = node_loop(env, logs, "realtime", 2.0, seconds,
                                             tag=f"realtime{suffix}", executor=executor,
                                             prefix=prefix)
        rt = out[f"realtime{suffix}"]
        log(f"  latency p50 {rt.get('latency_ms_p50')} ms, p99 {rt.get('latency_ms_p99')} ms "
            f"{rt.get('error', '')}")
        if executor == "events":
            # The same again with a recorder (normal priority), right after: what recording
            # costs the loop (issue #12).
            name = f"realtime{suffix}_recorded"
            log(f"ros: (c{suffix}_recorded) the same with the recorder, {seconds:g} s")
            out[name] = node_loop(env, logs, "realtime", 2.0, seconds, tag=name,
                                  executor=executor, prefix=prefix, record=True)
            rec = out[name]
            log(f"  latency p99 {rec.get('latency_ms_p99')} ms, recording "
                f"{rec.get('recording', {}).get('messages')} messages, "
                f"{rec.get('recording', {}).get('lost')} lost {rec.get('error', '')}")
    log("ros: (d) recorder throughput: a flood of 60000 messages on six topics")
    out["recorder_throughput"] = recorder_bench.recorder_throughput(env, logs)
    log(f"  {out['recorder_throughput'].get('messages_per_s')} messages/s")
    return out


if __name__ == "__main__":
    sys.exit(print_json(run_ros()))
