"""``make bench``'s verdicts come from benchmarks/goals.yaml: a goal is checked as written."""

import sys

from emps_control.launching import PACKAGE_ROOT

sys.path.insert(0, str(PACKAGE_ROOT / "benchmarks"))
import run  # noqa: E402


def _verdict(summary: dict, figure: str) -> str:
    for line in run.table(summary).splitlines():
        if line.startswith(figure + " "):
            return line.split()[-1]
    raise AssertionError(f"{figure} is not in the table")


def test_each_goal_is_checked_as_written():
    """``>= 50000``, ``<= 1 pp``, ``< 1 ms`` and a bare ``0`` pass and fail at their bounds."""
    cases = [("offline_steps_per_s", 50_000, "PASS"), ("offline_steps_per_s", 49_999, "FAIL"),
             ("recording_fifo_deadline_miss_cost_pp", 1.0, "PASS"),
             ("recording_fifo_deadline_miss_cost_pp", 1.01, "FAIL"),
             ("realtime_latency_p99_ms", 0.99, "PASS"), ("realtime_latency_p99_ms", 1.0, "FAIL"),
             ("lockstep_recorded_lost_samples", 0, "PASS"),
             ("lockstep_recorded_lost_samples", 1, "FAIL")]
    for figure, value, verdict in cases:
        assert _verdict({figure: value}, figure) == verdict, (figure, value)


def test_a_figure_without_a_goal_is_only_reported():
    """A ``-`` goal gives no verdict; a figure not measured is ``n/a``."""
    assert _verdict({"lockstep_samples_per_s": 1.0}, "lockstep_samples_per_s") == "-"
    assert _verdict({}, "offline_steps_per_s") == "n/a"
    recording = {"recording_deadline_miss_cost_pp", "recorder_to_realtime_message_rate"}
    assert recording <= set(run.GOALS)
