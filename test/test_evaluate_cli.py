"""emps_evaluate from the outside: options, JSON schema, plots and clear errors."""

import json
import os
import subprocess
import sys

import pytest

from emps_control.evaluate import main
from emps_control.metrics import METRIC_KEYS

PLANT_KEYS = {"resonance_hz", "max_motor_torque_nm", "max_friction_torque_nm", "friction_share",
              "hold_150n_torque_nm", "encoder_resolution_um", "sample_period_s"}


def test_json_schema_and_plots(tmp_path, capsys):
    """Two scenarios x two modes x two scales give eight runs with every metric, and PNGs."""
    out = tmp_path / "eval.json"
    code = main(["--scenario", "reversal", "--scenario", "disturbance", "--mode", "linear",
                 "--mode", "injected", "--disturbance-bandwidth-scale", "1.0",
                 "--disturbance-bandwidth-scale", "0.5", "--json", str(out),
                 "--plots", str(tmp_path / "plots")])
    assert code == 0
    result = json.loads(out.read_text())
    assert set(result["plant"]) == PLANT_KEYS
    assert len(result["runs"]) == 8
    for run in result["runs"]:
        assert {"scenario", "mode", "disturbance_bandwidth_scale", "metrics"} <= set(run)
        assert set(run["metrics"]) == set(METRIC_KEYS)
    pngs = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert "error_reversal_scale1.png" in pngs and "error_disturbance_scale0p5.png" in pngs
    assert "friction_estimate_injected_scale1.png" in pngs
    captured = capsys.readouterr()
    assert "[8/8]" in captured.err            # progress on stderr
    assert "peak_error_um" in captured.out    # the table on stdout


def test_params_override_changes_the_plant(tmp_path):
    """A ROS 2 parameter file overriding the plant changes the result; typos are errors."""
    override = tmp_path / "heavy.yaml"
    override.write_text("plant_sim:\n  ros__parameters:\n    friction_wheel:\n"
                        "      engaged: true\n")
    base, heavy = tmp_path / "base.json", tmp_path / "heavy.json"
    assert main(["--scenario", "disturbance", "--mode", "none", "--json", str(base)]) == 0
    assert main(["--scenario", "disturbance", "--mode", "none", "--params", str(override),
                 "--json", str(heavy)]) == 0
    share = [json.loads(p.read_text())["plant"]["friction_share"] for p in (base, heavy)]
    assert share[1] > share[0]
    typo = tmp_path / "typo.yaml"
    typo.write_text("controller:\n  ros__parameters:\n    lqr:\n      positon_tolerance: 1.0\n")
    assert main(["--scenario", "reversal", "--mode", "linear", "--params", str(typo)]) == 2


def test_plant_params_change_the_plant_but_not_the_design(tmp_path):
    """--plant-params models a plant off its design model: same gains, other result."""
    soft = tmp_path / "soft.yaml"
    soft.write_text("plant_sim:\n  ros__parameters:\n    coupling:\n      stiffness: 3.92\n")
    nominal, detuned = tmp_path / "nominal.json", tmp_path / "detuned.json"
    assert main(["--scenario", "reversal", "--mode", "linear", "--json", str(nominal)]) == 0
    assert main(["--scenario", "reversal", "--mode", "linear", "--plant-params", str(soft),
                 "--json", str(detuned)]) == 0
    a, b = (json.loads(p.read_text()) for p in (nominal, detuned))
    assert b["plant"]["resonance_hz"] < a["plant"]["resonance_hz"]
    assert b["runs"][0]["metrics"] != a["runs"][0]["metrics"]
    from emps_control.scenario import Setup
    setup = Setup.load(plant_overrides=[str(soft)])
    assert setup.model.stiffness == Setup.load().model.stiffness != setup.plant.stiffness


@pytest.mark.parametrize("argv", [["--mode", "bogus"], ["--scenario", "nowhere"],
                                  ["--adapt-cycles", "-1"]])
def test_bad_options_fail_clearly(argv):
    """Unknown modes or scenarios and negative counts are refused."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code not in (0, None)


def test_console_script_runs():
    """The installed executable runs (as ros2 run would start it)."""
    exe = os.path.join(os.path.dirname(sys.executable), "emps_evaluate")
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "emps_control.evaluate"]
    proc = subprocess.run(cmd + ["--scenario", "disturbance", "--mode", "linear"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "disturbance" in proc.stdout
