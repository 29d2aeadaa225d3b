"""emps_demo's run set-up without processes: what it does with the nodes' answers."""

import types

import pytest

from emps_control.demo_driver import DemoError
from emps_control.demo_run import Graph


def _graph(answers):
    """Return a Graph whose driver answers ``recorder/next_bag`` with ``answers`` in turn."""
    calls = []

    def trigger(name):      # as Driver.trigger: a refusal raises DemoError
        calls.append(name)
        success, message = answers[min(len(calls), len(answers)) - 1]
        if not success:
            raise DemoError(f"{name}: {message}")
        return message

    graph = Graph.__new__(Graph)    # no processes: only the driver is used
    graph.driver = types.SimpleNamespace(trigger=trigger, spin=lambda seconds: None)
    return graph, calls


def test_next_bag_waits_while_the_bag_before_still_drains():
    """A short run's bag may still drain when the next run starts: asked again until done."""
    draining = (False, "bag /x is still draining; try again once it is finalised")
    graph, calls = _graph([draining, draining, (True, "recording to /y")])
    graph._next_bag()
    assert calls == ["/recorder/next_bag"] * 3


def test_next_bag_fails_loudly_on_any_other_refusal():
    """Any other refusal (an existing output_dir, ...) ends the demo with the recorder's words."""
    graph, calls = _graph([(False, "output_dir /y exists already")])
    with pytest.raises(DemoError, match="exists already"):
        graph._next_bag()
    assert len(calls) == 1
