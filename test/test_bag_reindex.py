"""``emps_bag_reindex``: a bag whose recorder was SIGKILLed opens in rosbags again.

The recorder runs as a real process and is killed with SIGKILL; the bag is then reindexed by
the command line (``python -m emps_control.bag_reindex``) and read with rosbags only.
"""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest
from rosbags.highlevel import AnyReader
from test_recorder import _publish, _scan_mcap, _start_recorder, _wait_count

from emps_control.bag import BagWriter
from emps_control.bag_reader import read_bag, read_metadata


def _reindex(*paths) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "emps_control.bag_reindex", *map(str, paths)],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.ros
@pytest.mark.parametrize("flush_period", [0.0, 0.3])
def test_a_sigkilled_recording_is_readable_after_reindex(nodes, ros_node, spin_until, tmp_path,
                                                         flush_period):
    """Every message of a complete chunk comes back, in order, with its log time; no more."""
    bag = tmp_path / "killed"
    recorder = _start_recorder(nodes, bag, topics=["measurement"], chunk_size=4096,
                               flush_period=flush_period)
    n = 400
    _publish(ros_node, spin_until, n, with_trajectory=False)
    _wait_count(recorder, n)
    if flush_period:
        assert recorder.wait_for_log(r"recorded 400 messages", 5)
        spin_until(ros_node, lambda: False, 1.0)    # a few flush periods: all on disk
    recorder.send_signal(signal.SIGKILL)
    assert recorder.wait(10) == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(Exception):
        with AnyReader([bag]):
            pass
    _, _, _, chunks = _scan_mcap(bag / "killed_0.mcap")
    complete = [m for chunk in chunks for m in chunk]

    result = _reindex(bag)
    assert result.returncode == 0, result.stderr
    assert f"{len(complete)} messages recovered" in result.stdout
    messages = read_bag(bag)["/measurement"]
    assert [m.header.stamp.sec for _, m in messages] == [100 + i for i in range(len(complete))]
    assert [t for t, _ in messages] == [m.log_time for m in complete]
    if flush_period:
        assert len(messages) == n
    else:
        assert 0 < len(messages) < n      # the chunk in progress was lost with the process
    info = read_metadata(bag)
    assert info["message_count"] == len(complete)
    assert info["custom_data"]["emps_recorder.reindexed"] == "true"
    assert info["custom_data"]["emps_recorder.complete"] == "false"
    (topic,) = info["topics_with_message_count"]
    assert topic["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert (bag / "killed_0.mcap.truncated").is_file()    # the original is kept


def test_a_finalised_bag_keeps_its_mcap_and_gets_its_metadata_back(tmp_path):
    """Only metadata.yaml lost: it is rebuilt, the MCAP file is not touched."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    clock, time_type = store.types["rosgraph_msgs/msg/Clock"], \
        store.types["builtin_interfaces/msg/Time"]
    with BagWriter(tmp_path / "whole") as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for i in range(5):
            data = store.serialize_cdr(clock(clock=time_type(sec=i, nanosec=0)),
                                       "rosgraph_msgs/msg/Clock")
            writer.write("/clock", bytes(data), log_time_ns=10 + i)
    before = (tmp_path / "whole" / "whole_0.mcap").read_bytes()
    expected = read_metadata(tmp_path / "whole")
    (tmp_path / "whole" / "metadata.yaml").unlink()
    assert _reindex(tmp_path / "whole").returncode == 0
    assert (tmp_path / "whole" / "whole_0.mcap").read_bytes() == before
    rebuilt = read_metadata(tmp_path / "whole")
    assert rebuilt["message_count"] == expected["message_count"] == 5
    assert rebuilt["duration"] == expected["duration"]
    assert [m.clock.sec for _, m in read_bag(tmp_path / "whole")["/clock"]] == list(range(5))
    assert sorted(p.name for p in (tmp_path / "whole").iterdir()) == ["metadata.yaml",
                                                                     "whole_0.mcap"]


def test_nothing_to_recover_is_an_error(tmp_path):
    """No MCAP file, or one without a complete chunk: exit code 1 and why."""
    empty = tmp_path / "empty"
    empty.mkdir()
    result = _reindex(empty)
    assert result.returncode == 1 and "expected one .mcap file, found 0" in result.stderr
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x01" * 20)
    result = _reindex(cut)
    assert result.returncode == 1 and "no complete chunk" in result.stderr
    assert sorted(p.name for p in cut.iterdir()) == ["cut_0.mcap"]
