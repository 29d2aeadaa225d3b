"""The README's full-install recipe, as far as it cannot run here, agrees with the package.

``rosdep`` and ``ros2 bag`` are not available here; the rest of the ROS section runs in
``test_ros2_cli.py`` and ``test_launch.py``. What is checked here: ``--skip-keys`` names exactly
the manifest's keys rosdistro lacks, and the ``pip install`` lines pin what requirements.txt pins.
"""

from __future__ import annotations

import pathlib
import re

from catkin_pkg.package import parse_package

REPO = pathlib.Path(__file__).resolve().parent.parent


def _ros_section() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    return text.split("## Using it from a full ROS 2 Jazzy install", 1)[1].split("\n## ", 1)[0]


def test_skip_keys_are_the_manifests_keys_without_a_rosdep_rule():
    """``rosdep install ... --skip-keys "..."``: the ``*-pip`` keys of package.xml, no more."""
    (keys,) = re.findall(r'--skip-keys "([^"]+)"', _ros_section())
    manifest = parse_package(str(REPO / "package.xml"))
    unresolvable = {d.name for d in manifest.exec_depends if d.name.endswith("-pip")}
    assert set(keys.split()) == unresolvable


def test_pip_lines_pin_what_requirements_pin():
    """Each ``pip install name==version`` of the recipe is the pin of requirements.txt."""
    pins = dict(re.findall(r"(?m)^([\w.-]+)==([\w.]+)$",
                           (REPO / "requirements.txt").read_text(encoding="utf-8")))
    pins = {name.lower(): version for name, version in pins.items()}
    lines = [line for line in _ros_section().splitlines() if line.startswith("pip install")]
    wanted = re.findall(r"([\w.-]+)==([\w.]+)", " ".join(lines))
    assert {"control", "mcap", "mcap-ros2-support", "colcon-common-extensions"} <= \
        {name for name, _ in wanted}
    for name, version in wanted:
        assert pins.get(name.lower()) == version, name
