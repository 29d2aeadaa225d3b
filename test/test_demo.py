"""``emps_demo`` end to end: node processes, bags, metrics equal to offline, clean shutdown.

The demo runs as a subprocess, as ``make demo`` runs it, in a ROS domain of its own. Its bags are
read back with rosbags, its metrics compared with the offline ``emps_evaluate`` of the same
scenario and mode, and ``/proc`` is scanned for node processes it may have left behind (after a
normal end and after Ctrl-C).
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from emps_control import demo, demo_driver, demo_trace
from emps_control.bag_reader import read_bag, read_metadata
from emps_control.demo_run import NODE_NAMES
from emps_control.evaluate import evaluate
from emps_control.scenario import Setup

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BIN = pathlib.Path(sys.executable).parent
DEMO_TIMEOUT = 420.0
METRIC_KEYS = ("peak_error_um", "iae_um_ms", "rms_error_um", "settle_time_ms", "residual_um",
               "final_error_um", "max_abs_u_servo_v")
SCENARIOS = ("reversal", "disturbance")
MODE = "injected"
MODES = (MODE, "linear")    # two: the compensation is switched between runs on one graph
ADAPT_CYCLES = 2


def _domain_id(offset: int = 0) -> int:
    """Return a domain outside the test session's (1..200) and the launching default (1..100)."""
    return 201 + (os.getpid() + offset) % 32


def _demo_command(*args: str) -> list[str]:
    script = BIN / "emps_demo"
    if script.is_file():
        return [str(script), *args]
    return [sys.executable, "-c", "import sys; from emps_control.demo import main; "
            "sys.exit(main())", *args]


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_demo(out: pathlib.Path, domain: int, *args: str) -> subprocess.Popen:
    command = _demo_command("--out", str(out), "--domain-id", str(domain), *args)
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, preexec_fn=_default_sigint)


def _leftovers(out: pathlib.Path, domain: int) -> list[str]:
    """List the processes that are nodes of the demo's graph or mention its output folder."""
    found = []
    me = os.getpid()
    for entry in pathlib.Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue      # gone, or not ours to read
        in_domain = f"ROS_DOMAIN_ID={domain}".encode() in environ
        is_node = any(name in cmdline for name in (*NODE_NAMES, "emps_demo"))
        if (in_domain and is_node) or str(out) in cmdline:
            found.append(f"{entry.name}: {cmdline}")
    return found


def _wait_no_leftovers(out: pathlib.Path, domain: int, timeout: float = 5.0) -> list[str]:
    deadline = time.monotonic() + timeout
    while True:
        left = _leftovers(out, domain)
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.1)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """Run the demo once (injected, reversal + disturbance, adaptation); yield its results."""
    out = tmp_path_factory.mktemp("demo") / "out"
    json_path = out.parent / "demo.json"
    domain = _domain_id()
    args = ["--json", str(json_path), "--adapt-cycles", str(ADAPT_CYCLES)]
    for mode in MODES:
        args += ["--mode", mode]
    for scenario in SCENARIOS:
        args += ["--scenario", scenario]
    started = time.monotonic()
    process = _start_demo(out, domain, *args)
    try:
        stdout, stderr = process.communicate(timeout=DEMO_TIMEOUT)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
        pytest.fail(f"emps_demo took more than {DEMO_TIMEOUT:g} s\n{stderr[-5000:]}")
    elapsed = time.monotonic() - started
    return {"code": process.returncode, "stdout": stdout, "stderr": stderr, "out": out,
            "json": json_path, "domain": domain, "elapsed": elapsed}


def _result(demo_run) -> dict:
    assert demo_run["code"] == 0, demo_run["stderr"][-5000:]
    return json.loads(demo_run["json"].read_text(encoding="utf-8"))


def _exit_report(demo_run, run: dict, bad: dict) -> str:
    """Say which node of which run exited with what, with the end of that node's log."""
    name = f"{run['scenario']}_{run['mode']}"
    logs = sorted((demo_run["out"] / "logs" / name).glob("*.log"))
    tails = [f"----- {log.name} -----\n{log.read_text(errors='replace')[-3000:]}"
             for log in logs if any(log.name.startswith(f"{name}.{node}") for node in bad)]
    return f"{name}: nodes exited with {bad}\n" + "\n".join(tails)


def test_exits_0_and_prints_the_table(demo_run):
    """Exit code 0; the metrics table on stdout, progress on stderr."""
    assert demo_run["code"] == 0, demo_run["stderr"][-5000:]
    assert "peak_error_um" in demo_run["stdout"]
    for scenario in SCENARIOS:
        for mode in MODES:
            assert f"{scenario} {mode}" in demo_run["stderr"]
    assert "set_adapt" in demo_run["stderr"]
    print(f"demo wall time {demo_run['elapsed']:.1f} s")


def test_json_has_the_emps_evaluate_schema(demo_run):
    """``{"plant": ..., "runs": [{"scenario", "mode", "disturbance_bandwidth_scale", ...}]}``."""
    result = _result(demo_run)
    assert isinstance(result["plant"], dict) and result["plant"]
    runs = result["runs"]
    assert [(r["scenario"], r["mode"]) for r in runs] == [(s, m) for s in SCENARIOS for m in MODES]
    for run in runs:
        assert isinstance(run["disturbance_bandwidth_scale"], float)
        assert set(METRIC_KEYS) <= set(run["metrics"])
        assert run["lockstep_misses"] == 0
        assert run["late_commands"] == 0
        bad = {node: code for node, code in run["node_exit_codes"].items() if code != 0}
        assert not bad, _exit_report(demo_run, run, bad)


def test_bags_hold_every_sample(demo_run):
    """Each run's bag reads with rosbags: all topics, every sample of the run on each."""
    result = _result(demo_run)
    for run in result["runs"]:
        bag = demo_run["out"] / "bags" / f"{run['scenario']}_{run['mode']}"
        assert pathlib.Path(run["bag"]) == bag
        assert read_metadata(bag)["message_count"] > 0
        messages = read_bag(bag)
        topics = {f"/{t.lstrip('/')}" for t in demo_trace.RECORDED_TOPICS}
        assert topics <= set(messages)
        samples = run["samples"]
        period_ns = round(run["sample_period_s"] * 1e9)

        def stamps(topic):
            return [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                    for _, m in messages[topic]]

        run_stamps = [k * period_ns for k in range(samples)]
        # Every sample of the run once and in order on each loop topic: measurement = reference
        # = command = ground truth = controller state = the run's number of samples. Only the
        # start-up handshake repeats: the plant offers sample 0 again every 0.1 s until it is
        # answered, each answered the same way (the reference generator with samples 0 and 1),
        # and the lossless recorder keeps each offer.
        for topic in ("/measurement", "/reference", "/command", "/ground_truth",
                      "/controller_state"):
            inside = [s for s in stamps(topic) if s < samples * period_ns]
            last_offer = max((i for i, s in enumerate(inside) if s == 0), default=0)
            assert set(inside[:last_offer]) <= {0, period_ns}, (topic, inside[:last_offer])
            assert inside[last_offer:] == run_stamps, (topic, len(inside), samples)
        # The start-up offers: the plant had matched the recorder before it was started, so
        # the bag has every offer of sample 0 (ground truth goes with each), and the controller
        # can have answered only offers it received.
        offers = {topic: stamps(topic).count(0) for topic in ("/measurement", "/ground_truth",
                                                              "/command")}
        assert offers["/measurement"] == offers["/ground_truth"] >= offers["/command"] >= 1, \
            offers
        # After the run the plant is stopped while it publishes: the tail may differ by one
        # message (a message in flight when its publisher exits), never more.
        tails = {topic: sum(s >= samples * period_ns for s in stamps(topic))
                 for topic in ("/measurement", "/command")}
        assert abs(tails["/measurement"] - tails["/command"]) <= 1, tails
        measured = [s for s in stamps("/measurement") if s > 0]
        assert measured == sorted(set(measured))
        counts = {topic: len(msgs) for topic, msgs in messages.items()}
        plant_samples = max(int(next(kv.value for kv in m.status[0].values if kv.key == "samples"))
                            for _, m in messages["/plant_state"])
        assert plant_samples <= counts["/measurement"] + 1


def test_metrics_equal_the_offline_evaluation(demo_run):
    """The ROS run's metrics (from its bag) equal ``emps_evaluate``'s within 1 %."""
    result = _result(demo_run)
    setup = Setup.load()
    scale = result["runs"][0]["disturbance_bandwidth_scale"]
    offline, _ = evaluate(setup, list(SCENARIOS), list(MODES), [scale])
    for ros, ref in zip(result["runs"], offline):
        assert (ros["scenario"], ros["mode"]) == (ref["scenario"], ref["mode"])
        for key in METRIC_KEYS:
            expected = ref["metrics"][key]
            if expected is None:
                assert ros["metrics"][key] is None, key
            else:
                assert ros["metrics"][key] == pytest.approx(expected, rel=0.01, abs=1e-3), \
                    (ros["scenario"], ros["mode"], key)


def test_plots_are_written(demo_run):
    """The evaluation figures and the adaptation plot are PNGs in <out>/plots."""
    _result(demo_run)
    plots = demo_run["out"] / "plots"
    names = {p.name for p in plots.glob("*.png")}
    for scenario in SCENARIOS:
        assert any(n.startswith(f"error_{scenario}") for n in names), names
    assert any(n.startswith(f"friction_estimate_{MODE}") for n in names), names
    assert "adaptation.png" in names
    for name in names:
        assert (plots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_adaptation_converges_via_set_adapt(demo_run):
    """M_S+- move from their initial values to what offline adaptation learns, then freeze."""
    result = _result(demo_run)
    adaptation = result["adaptation"]
    assert adaptation["cycles"] == ADAPT_CYCLES
    assert adaptation["adapt_switched_off"]
    assert adaptation["lockstep_misses"] == 0     # else the offline comparison cannot hold
    assert len(adaptation["per_cycle"]) == ADAPT_CYCLES
    last = adaptation["per_cycle"][-1]
    assert last["ms_pos_nm"] != pytest.approx(adaptation["initial_ms_pos_nm"], rel=0.02)
    assert last["ms_pos_nm"] == pytest.approx(adaptation["offline_ms_pos_nm"], rel=0.02)
    assert last["ms_neg_nm"] == pytest.approx(adaptation["offline_ms_neg_nm"], rel=0.02)
    series = demo_trace.controller_state_series(pathlib.Path(adaptation["bag"]))
    assert series["adapt"].max() == 1.0 and series["adapt"][-1] == 0.0
    frozen = series["adapt"] == 0.0
    # after set_adapt(false), M_S+- stay where adaptation left them
    tail = frozen & (series["time"] > adaptation["per_cycle"][-1]["end_time_s"])
    assert tail.any()
    assert len(set(series["ms_pos"][tail])) == 1 and len(set(series["ms_neg"][tail])) == 1


def test_one_graph_serves_every_run(demo_run):
    """Each node was started once for all runs (one log each), each run has its own bag."""
    result = _result(demo_run)
    logs = sorted(p.name for p in (demo_run["out"] / "logs").glob("*.log"))
    assert logs == sorted(f"graph.{node}.log" for node in NODE_NAMES)
    bags = {pathlib.Path(run["bag"]) for run in result["runs"]}
    bags.add(pathlib.Path(result["adaptation"]["bag"]))
    assert len(bags) == len(SCENARIOS) * len(MODES) + 1


def test_no_process_left_behind(demo_run):
    """No node of the demo's graph (or mentioning its output folder) outlives it."""
    _result(demo_run)
    assert _wait_no_leftovers(demo_run["out"], demo_run["domain"]) == []


def test_ctrl_c_stops_everything_and_finalises_the_bag(tmp_path):
    """SIGINT during a run: exit 130, no node left, the bag in progress is finalised."""
    out = tmp_path / "out"
    domain = _domain_id(offset=7)
    process = _start_demo(out, domain, "--mode", "none", "--scenario", "reversal",
                          "--adapt-cycles", "0")
    bag = out / "bags" / "reversal_none"
    try:
        deadline = time.monotonic() + 120
        # the recorder has created its bag: all four nodes are up
        while not list(bag.glob("*.mcap")) and time.monotonic() < deadline \
                and process.poll() is None:
            time.sleep(0.1)
        assert process.poll() is None, process.communicate()[1][-5000:]
        time.sleep(1.0)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130, stderr[-5000:]
    assert "interrupted" in stderr
    assert _wait_no_leftovers(out, domain) == []
    # finalised: metadata.yaml written, readable with rosbags
    assert read_metadata(bag)["relative_file_paths"]
    read_bag(bag)


def test_an_incomplete_bag_fails_the_run_loudly(monkeypatch, tmp_path):
    """A bag missing samples: DemoError naming them, after one recording (none again)."""
    setup = Setup.load()
    args = type("Args", (), {"out": str(tmp_path)})()
    runner = demo.Demo(args, setup, driver=None, env={})
    recordings = []

    def record(name, scenario, mode, samples, duration):
        recordings.append(name)
        info = {"complete": False, "missing": {"command": [412, 413]},
                "counts": {"measurement": samples, "command": samples - 2}, "plant_state": {}}
        return {}, info, {}, {}

    monkeypatch.setattr(runner, "_record", record)
    with pytest.raises(demo_driver.DemoError, match=r"misses samples .*'command': \[412, 413\]"):
        runner.scenario_run("reversal", MODE, "[1/1]")
    assert recordings == [f"reversal_{MODE}"]
