"""The package's manifest, and the install layout a real ``colcon build`` gives ``ros2 run``.

The colcon build is the session's (conftest ``colcon_workspace``: a copy of the source built
under pytest's temporary directory), with the interpreter that runs the tests, so the installed
scripts use the same virtualenv (and its ROS 2 wheels) as everything else.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest
from catkin_pkg.package import parse_package

REPO = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = "emps_control"

EXECUTABLES = {
    "plant_sim": "emps_control.nodes.plant_node:main",
    "emps_plant_report": "emps_control.plant_report:main",
    "reference_generator": "emps_control.nodes.reference_node:main",
    "controller": "emps_control.nodes.controller_node:main",
    "recorder": "emps_control.nodes.recorder_node:main",
    "emps_evaluate": "emps_control.evaluate:main",
    "emps_design_report": "emps_control.design_report:main",
    "emps_demo": "emps_control.demo:main",
    "emps_identify": "emps_control.identify:main",
    "emps_rig_replay": "emps_control.rig:main",
    "emps_bag_reindex": "emps_control.bag_reindex:main",
    "emps_parameter_doc": "emps_control.parameter_doc:main",
}

EXEC_DEPENDS = {
    "rclpy",
    "std_msgs",
    "sensor_msgs",
    "trajectory_msgs",
    "diagnostic_msgs",
    "rosgraph_msgs",
    "builtin_interfaces",
    "std_srvs",
    "ament_index_python",
    "python3-numpy",
    "python3-scipy",
    "python3-yaml",
    "python3-matplotlib",
    "python3-control-pip",
    "python3-mcap-pip",
}
TEST_DEPENDS = {"ament_flake8", "ament_pep257", "python3-pytest"}

# What a build must never leave in the source tree.
BUILD_LITTER = ("build", "install", "log", f"{PACKAGE}.egg-info", "dist")


def _file_names(folder: pathlib.Path, pattern: str) -> set[str]:
    return {p.name for p in folder.glob(pattern) if p.is_file()}


@pytest.fixture(scope="module")
def manifest():
    """Parse package.xml once for the module."""
    return parse_package(str(REPO / "package.xml"))


def test_manifest_is_format_3_apache(manifest):
    """Format 3, Apache-2.0, ament_python, and valid by catkin_pkg's rules."""
    assert manifest.package_format == 3
    assert manifest.name == PACKAGE
    assert manifest.version == "0.1.0"
    assert [str(lic) for lic in manifest.licenses] == ["Apache-2.0"]
    assert [m.email for m in manifest.maintainers] == ["emps@example.com"]
    assert manifest.get_build_type() == "ament_python"
    manifest.validate()


def test_manifest_dependencies(manifest):
    """The manifest declares every runtime and test dependency."""
    exec_depends = {d.name for d in manifest.exec_depends}
    test_depends = {d.name for d in manifest.test_depends}
    assert EXEC_DEPENDS <= exec_depends, sorted(EXEC_DEPENDS - exec_depends)
    assert TEST_DEPENDS <= test_depends, sorted(TEST_DEPENDS - test_depends)


def test_resource_marker_and_license_exist():
    """The ament index marker and the full licence text ship with the source."""
    assert (REPO / "resource" / PACKAGE).is_file()
    assert "Apache License" in (REPO / "LICENSE").read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def colcon_install(colcon_workspace):
    """Return the package prefix of the session's colcon build (conftest ``colcon_workspace``)."""
    prefix = colcon_workspace / "install" / PACKAGE
    assert prefix.is_dir(), f"colcon installed nothing into {prefix}"
    return prefix


def test_colcon_build_leaves_the_source_tree_clean(colcon_workspace):
    """The build ran in its own workspace: no build, install or log folder in the repo."""
    litter = [name for name in BUILD_LITTER if (REPO / name).exists()]
    assert not litter, f"build output in the repo: {litter}"


def test_ros2_run_executables(colcon_install):
    """``ros2 run emps_control <name>`` finds each console script in ``lib/emps_control``."""
    lib = colcon_install / "lib" / PACKAGE
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file(), f"missing {exe}"
        assert os.access(exe, os.X_OK), f"not executable: {exe}"
        first_line = exe.read_text(encoding="utf-8").splitlines()[0]
        assert first_line.startswith("#!") and "python" in first_line, first_line
    assert {p.name for p in lib.iterdir()} == set(EXECUTABLES)


def test_installed_entry_points(colcon_install):
    """The installed metadata maps each executable to its ``module:main``."""
    pattern = "lib/python3*/site-packages/*.egg-info/entry_points.txt"
    (entry_points,) = colcon_install.glob(pattern)
    lines = [line.strip() for line in entry_points.read_text(encoding="utf-8").splitlines()]
    installed = {}
    for line in lines:
        if "=" in line:
            name, target = (part.strip() for part in line.split("=", 1))
            installed[name] = target
    assert installed == EXECUTABLES


def test_installed_python_packages(colcon_install):
    """Both Python packages (and the nodes subpackage) are installed."""
    (site,) = colcon_install.glob("lib/python3*/site-packages")
    for package in ("emps_control", "emps_control/nodes", "emps_plant_sim"):
        assert (site / package / "__init__.py").is_file(), package


def test_ament_index_and_share(colcon_install):
    """Index marker, manifest, config and launch files land in the share folder."""
    share = colcon_install / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    assert (share / PACKAGE / "package.xml").is_file()
    expected_config = _file_names(REPO / "config", "*.yaml")
    assert expected_config, "config/ holds no *.yaml"
    assert _file_names(share / PACKAGE / "config", "*.yaml") == expected_config
    assert _file_names(share / PACKAGE / "data" / "emps_benchmark", "*") == \
        _file_names(REPO / "data" / "emps_benchmark", "*")
    expected_launch = _file_names(REPO / "launch", "*.launch.py")
    if expected_launch:
        assert _file_names(share / PACKAGE / "launch", "*.launch.py") == expected_launch


def _run_in_prefix(prefix: pathlib.Path, code: str, pythonpath: str | None = None) -> dict:
    """Run ``code`` (printing JSON) in a fresh interpreter that sees only ``prefix`` in the index.

    A subprocess, because ament_index_python caches what it read from AMENT_PREFIX_PATH.
    """
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = str(prefix)
    if pythonpath is None:
        env.pop("PYTHONPATH", None)
    else:
        env["PYTHONPATH"] = pythonpath
    result = subprocess.run(
        [sys.executable, "-c", code],
        cwd=prefix,
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_ament_index_resolves_prefix(colcon_install):
    """ament_index_python finds the package at the colcon prefix."""
    found = _run_in_prefix(
        colcon_install,
        "import json\n"
        "from ament_index_python.packages import get_package_prefix, "
        "get_package_share_directory\n"
        f"print(json.dumps([get_package_prefix('{PACKAGE}'), "
        f"get_package_share_directory('{PACKAGE}')]))\n",
    )
    prefix, share = (os.path.realpath(path) for path in found)
    assert prefix == os.path.realpath(colcon_install)
    assert share == os.path.realpath(colcon_install / "share" / PACKAGE)


def test_installed_package_finds_installed_config(colcon_install):
    """The installed ``emps_control.config`` falls back to the share folder, not the source.

    The parameter schemas are package data: the installed modules load every node's from
    site-packages.
    """
    (site,) = colcon_install.glob("lib/python3*/site-packages")
    found = _run_in_prefix(
        colcon_install,
        "import json\n"
        "import emps_control.config as c\n"
        "from emps_plant_sim import params\n"
        "print(json.dumps([c.__file__, str(c.config_dir()), str(params.SCHEMA_DIR)]"
        " + [len(c.node_schema(node).rules) for node in c.NODES]))\n",
        pythonpath=str(site),
    )
    module, config, plant_schemas = (os.path.realpath(path) for path in found[:3])
    assert module.startswith(os.path.realpath(site) + os.sep), module
    assert config == os.path.realpath(colcon_install / "share" / PACKAGE / "config")
    assert plant_schemas.startswith(os.path.realpath(site) + os.sep), plant_schemas
    assert all(count > 0 for count in found[3:]), found


def test_wheel_holds_the_parameter_schemas(tmp_path):
    """A wheel (what pip installs from a clean clone) carries every schema file."""
    import shutil
    import zipfile

    import ros2_cli

    source = tmp_path / "src"      # a copy: a build leaves build/ and *.egg-info behind
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(*ros2_cli.NOT_SOURCE))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path / "dist"), str(source)], check=True,
                   capture_output=True, timeout=300)
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    schemas = sorted(str(p.relative_to(REPO)) for p in REPO.glob("*/schema/*.yaml"))
    assert len(schemas) == 5 and set(schemas) <= names, sorted(names)
