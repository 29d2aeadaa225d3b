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

from common import ROOT, VENV_BIN, Proc, cpu_seconds, log, processes, ros_bench_env  # noqa: E402,I001

PROBE = Path(__file__).resolve().parent / "ros_probe.py"
EVENTS_LAUNCHER = Path(__file__).resolve().parent / "events_launcher.py"
PYTHON = sys.executable
NODES = ("plant_sim", "reference_generator", "controller")
NODE_MODULES = {"plant_sim": ROOT / "emps_plant_sim" / "node.py",
                "reference_generator": ROOT / "emps_control" / "nodes" / "reference_node.py",
                "controller": ROOT / "emps_control" / "nodes" / "controller_node.py"}


def _json_line(text: str):
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                continue
    return None


def _wait(proc: Proc, timeout: float, watch=None) -> bool:
    """Wait for ``proc`` to exit; meanwhile append (monotonic, {name: CPU s}) of ``watch``."""
    deadline = time.monotonic() + timeout
    while proc.alive():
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


def nodes_missing() -> str | None:
    """Why the node graph cannot be benchmarked (None if the executables and modules exist)."""
    missing = [name for name in NODES if not (VENV_BIN / name).is_file()]
    missing += [str(path.relative_to(ROOT)) for path in NODE_MODULES.values()
                if not path.is_file()]
    return f"missing: {', '.join(missing)}" if missing else None


def pingpong(env: dict, logs: Path, warmup: float = 2.0, duration: float = 10.0,
             executor: str = "single") -> dict:
    """Measure (a): round trips/s of two bare rclpy processes with the loop's types and QoS."""
    extra = ["events"] if executor == "events" else []
    with processes() as procs:
        pong = Proc([PYTHON, str(PROBE), "pong", *extra], env, logs / f"pong_{executor}.log",
                    "pong")
        procs.append(pong)
        ping = Proc([PYTHON, str(PROBE), "ping", str(warmup), str(duration), *extra], env,
                    logs / f"ping_{executor}.log", "ping")
        procs.append(ping)
        series = []
        finished = _wait(ping, warmup + duration + 60.0, ({"pong": pong}, series))
        rss = {"pong": pong.peak_rss_mb()}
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
              plant_params=(), tag: str | None = None, events: bool = False) -> dict:
    """Measure (b)/(c): the three nodes closed in ``mode``, via the monitor and plant_state."""
    tag = f"{tag or mode}_"
    with processes() as procs:
        started = {}
        plant_args = ["--ros-args", "-p", f"timing_mode:={mode}", "-p", "autostart:=false"]
        for param in plant_params:
            plant_args += ["-p", param]
        for name, args in (("plant_sim", plant_args), ("reference_generator", []),
                           ("controller", [])):
            cmd = ([PYTHON, str(EVENTS_LAUNCHER), name] if events else [str(VENV_BIN / name)])
            if events and not args:
                args = ["--ros-args"]
            started[name] = Proc([*cmd, *args], env, logs / f"{tag}{name}.log", name)
            procs.append(started[name])
        monitor_args = ["monitor", str(warmup), str(duration), "start"]
        if mode == "realtime":
            monitor_args.append("latency")
        monitor = Proc([PYTHON, str(PROBE), *monitor_args], env, logs / f"{tag}monitor.log",
                       "monitor")
        procs.append(monitor)
        series = []
        finished = _wait(monitor, warmup + duration + 90.0, (started, series))
        rss = {name: proc.peak_rss_mb() for name, proc in started.items()}
        alive = {name: proc.alive() for name, proc in started.items()}
        result = _json_line(monitor.log_text()) if finished else None
        codes = {}
        for name, proc in started.items():
            codes[name] = proc.stop()
        out = {"peak_rss_mb": rss, "alive_at_end": alive, "exit_codes": codes,
               "logs": str(logs)}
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
    """All ROS figures (see README); node figures are None with a reason if the nodes fail."""
    env = ros_bench_env()
    logs = Path(tempfile.mkdtemp(prefix="emps_bench_ros_"))
    log(f"ros: domain {env['ROS_DOMAIN_ID']}, logs in {logs}")
    out: dict = {"ros_domain_id": int(env["ROS_DOMAIN_ID"])}
    log(f"ros: (a) rclpy ping-pong, {pingpong_s:g} s")
    out["pingpong"] = pingpong(env, logs, duration=pingpong_s)
    log(f"  {out['pingpong'].get('roundtrips_per_s')} round trips/s")
    log(f"ros: (a') the same ping-pong on rclpy's EventsExecutor, {pingpong_s:g} s")
    out["pingpong_events_executor"] = pingpong(env, logs, duration=pingpong_s, executor="events")
    log(f"  {out['pingpong_events_executor'].get('roundtrips_per_s')} round trips/s")
    reason = nodes_missing()
    if reason:
        out["lockstep"] = out["realtime"] = {"error": reason}
        return out
    log(f"ros: (b) lockstep loop of the three nodes, {lockstep_s:g} s")
    out["lockstep"] = node_loop(env, logs, "lockstep", 2.0, lockstep_s)
    log(f"  {out['lockstep'].get('samples_per_s')} samples/s "
        f"{out['lockstep'].get('error', '')}")
    log(f"ros: (b') lockstep without /clock (plant publish_clock:=false), {lockstep_s:g} s")
    out["lockstep_no_clock"] = node_loop(env, logs, "lockstep", 2.0, lockstep_s,
                                         ["publish_clock:=false"], "lockstep_no_clock")
    log(f"  {out['lockstep_no_clock'].get('samples_per_s')} samples/s")
    log(f"ros: (b'') lockstep with the nodes on EventsExecutor (events_launcher.py), "
        f"{lockstep_s:g} s")
    out["lockstep_events_executor"] = node_loop(env, logs, "lockstep", 2.0, lockstep_s,
                                                tag="lockstep_events", events=True)
    log(f"  {out['lockstep_events_executor'].get('samples_per_s')} samples/s "
        f"{out['lockstep_events_executor'].get('error', '')}")
    log(f"ros: (c) realtime loop at 1 kHz, {realtime_s:g} s")
    out["realtime"] = node_loop(env, logs, "realtime", 2.0, realtime_s)
    log(f"  latency p50 {out['realtime'].get('latency_ms_p50')} ms, "
        f"p99 {out['realtime'].get('latency_ms_p99')} ms {out['realtime'].get('error', '')}")
    short = min(realtime_s, 10.0)
    log(f"ros: (c') realtime with the nodes on EventsExecutor, {short:g} s")
    out["realtime_events_executor"] = node_loop(env, logs, "realtime", 2.0, short,
                                                tag="realtime_events", events=True)
    log(f"  latency p50 {out['realtime_events_executor'].get('latency_ms_p50')} ms "
        f"{out['realtime_events_executor'].get('error', '')}")
    return out


def main() -> int:
    """Print the ROS results as JSON on stdout."""
    print(json.dumps(run_ros(), indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
