"""Acceptance tests of emps_identify: the EMPS benchmark's published IDIM-LS results and bags."""

import hashlib
import json
import math
import pathlib

import numpy as np
import pytest
from conftest import shared_benchmark_dir

from emps_control import identify
from emps_control.config import benchmark_file, load_params

REPO = pathlib.Path(__file__).resolve().parents[1]
LEAD = 0.004




@pytest.fixture(scope="module")
def benchmark():
    """Identification result on the shipped DATA_EMPS.mat, and the published values."""
    record = identify.default_record()
    published = json.loads(benchmark_file("params.json").read_text(encoding="utf-8"))
    return identify.identify(identify.read_record(record)), published, record


def test_shipped_record_is_the_benchmark_original():
    """data/emps_benchmark holds the original .mat (its sha256) and the shared params.json."""
    mat = benchmark_file("DATA_EMPS.mat")
    digest, name = benchmark_file("SHA256SUMS").read_text(encoding="utf-8").split()
    assert name == mat.name and hashlib.sha256(mat.read_bytes()).hexdigest() == digest
    shared = shared_benchmark_dir()
    if not shared.is_dir():
        pytest.skip(f"{shared} absent: the shipped copy is checked against its own SHA256SUMS")
    assert f"{digest}  {name}" in (shared / "SHA256SUMS").read_text(encoding="utf-8")
    assert benchmark_file("params.json").read_bytes() == (shared / "params.json").read_bytes()


def test_mat_reads_as_the_shared_csv():
    """``read_record`` of the .mat gives exactly the CSV's columns (force = gtau * vir)."""
    csv = shared_benchmark_dir() / "DATA_EMPS.csv"
    if not csv.is_file():
        pytest.skip(f"{csv} absent")
    mat, table = identify.read_record(identify.default_record()), identify.read_csv(csv)
    for name in ("t", "q", "force"):
        np.testing.assert_array_equal(getattr(mat, name), getattr(table, name))


def test_cli_defaults_to_the_shipped_record(capsys):
    """``emps_identify`` without ``--data`` identifies the shipped record."""
    assert identify.main([]) == 0
    captured = capsys.readouterr()
    assert "DATA_EMPS.mat" in captured.err and "Fc" in captured.out


def _values(result, model):
    return {k: v["value"] for k, v in result["models"][model]["parameters"].items()}


def _close(measured, published, tolerance):
    bad = {
        k: (measured[k], ref, 100.0 * (measured[k] / ref - 1.0))
        for k, ref in published.items()
        if abs(measured[k] / ref - 1.0) > tolerance
    }
    assert not bad, f"outside {100 * tolerance} % (measured, published, deviation %): {bad}"


def test_benchmark_symmetric_parameters(benchmark):
    """The symmetric model reproduces the published M, Fv, Fc, offset within 0.5 %."""
    result, published, _ = benchmark
    pub = published["published_IDIM_LS_symmetric"]
    ref = {"M": pub["M_kg"], "Fv": pub["Fv_Ns_per_m"], "Fc": pub["Fc_N"], "offset": pub["offset_N"]}
    _close(_values(result, "symmetric"), ref, 0.005)
    fit = result["models"]["symmetric"]
    assert fit["relative_error_pct"] == pytest.approx(pub["relative_error_pct"], abs=0.02)
    assert fit["condition_number"] == pytest.approx(pub["condition_number"], rel=0.005)
    stds = {k: v["std"] for k, v in fit["parameters"].items()}
    for name, key in (("M", "M_std"), ("Fv", "Fv_std"), ("Fc", "Fc_std"), ("offset", "offset_std")):
        assert stds[name] == pytest.approx(pub[key], rel=0.02)


def test_benchmark_asymmetric_parameters(benchmark):
    """The asymmetric model reproduces the published M, Fv+-, Fc+- within 1 %."""
    result, published, _ = benchmark
    pub = published["published_IDIM_LS_asymmetric_friction"]
    ref = {
        "M": pub["M_kg"],
        "Fv_plus": pub["Fv_plus_Ns_per_m"],
        "Fc_plus": pub["Fc_plus_N"],
        "Fv_minus": pub["Fv_minus_Ns_per_m"],
        "Fc_minus": pub["Fc_minus_N"],
    }
    _close(_values(result, "asymmetric"), ref, 0.01)
    fit = result["models"]["asymmetric"]
    assert fit["relative_error_pct"] == pytest.approx(pub["relative_error_pct"], abs=0.02)
    assert fit["condition_number"] == pytest.approx(pub["condition_number"], rel=0.005)


def test_benchmark_sign_before_decimation_matters(benchmark):
    """Taking the sign after decimating the velocity does not give the published Coulomb force."""
    _, published, record = benchmark
    dq, ddq, force, _ = identify.preprocess(identify.read_record(record))
    dec = [identify.decimate_matlab(x, 10) for x in (dq, ddq, force)]
    w = identify.regressor("symmetric", dec[0], dec[1])
    fit = identify.least_squares(w, dec[2], identify.MODELS["symmetric"])
    fc = fit["parameters"]["Fc"]["value"]
    assert abs(fc / published["published_IDIM_LS_symmetric"]["Fc_N"] - 1.0) > 0.02


def _trajectory(duration=12.0, rate=1000.0):
    """Smooth back-and-forth carriage motion with several velocity reversals."""
    t = np.arange(int(duration * rate)) / rate
    w1, w2 = 2 * math.pi * 0.25, 2 * math.pi * 0.9
    q = 0.1 * (1 - np.cos(w1 * t)) + 0.01 * np.sin(w2 * t)
    dq = 0.1 * w1 * np.sin(w1 * t) + 0.01 * w2 * np.cos(w2 * t)
    ddq = 0.1 * w1**2 * np.cos(w1 * t) - 0.01 * w2**2 * np.sin(w2 * t)
    return t, q, dq, ddq


def _write_bag(path, t, q, motor_torque, u_servo, *, t0=100.0, skip=()):
    """Write a rosbag2 (v9, MCAP) with our ``ground_truth`` and ``command`` JointStates.

    Samples whose index is in ``skip`` are left out, as a recorder under load drops messages.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    joint_state = store.types["sensor_msgs/msg/JointState"]
    header = store.types["std_msgs/msg/Header"]
    stamp_type = store.types["builtin_interfaces/msg/Time"]
    msgtype = joint_state.__msgtype__
    screw = q / (LEAD / (2 * math.pi))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        truth = writer.add_connection("/ground_truth", msgtype, typestore=store)
        command = writer.add_connection("/command", msgtype, typestore=store)
        for k, tk in enumerate(t):
            if k in skip:
                continue
            ns = int(round((t0 + tk) * 1e9))
            head = header(stamp=stamp_type(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
            msg = joint_state(
                header=head,
                name=["motor", "screw", "carriage"],
                position=np.array([screw[k], screw[k], q[k]]),
                velocity=np.zeros(3),
                effort=np.array([motor_torque[k], 0.0, 0.0]),
            )
            writer.write(truth, ns, store.serialize_cdr(msg, msgtype))
            cmd = joint_state(
                header=head,
                name=["motor"],
                position=np.zeros(0),
                velocity=np.zeros(0),
                effort=np.array([u_servo[k]]),
            )
            writer.write(command, ns, store.serialize_cdr(cmd, msgtype))


@pytest.mark.parametrize(
    "model, truth, skip",
    [
        ("symmetric", {"M": 80.0, "Fv": 150.0, "Fc": 18.0, "offset": -2.0}, ()),
        (
            "asymmetric",
            {"M": 80.0, "Fv_plus": 130.0, "Fc_plus": 17.0, "Fv_minus": 170.0, "Fc_minus": 21.0},
            (),
        ),
        ("symmetric", {"M": 80.0, "Fv": 150.0, "Fc": 18.0, "offset": -2.0}, (1234, 5000, 5001)),
    ],
    ids=["symmetric", "asymmetric", "dropped-messages"],
)
def test_bag_recovers_known_parameters(tmp_path, model, truth, skip):
    """A synthetic bag of a rigid body with known friction yields those parameters back.

    Dropped messages are bridged by interpolation onto the uniform grid.
    """
    t, q, dq, ddq = _trajectory()
    if model == "symmetric":
        force = truth["M"] * ddq + truth["Fv"] * dq + truth["Fc"] * np.sign(dq) + truth["offset"]
    else:
        pos = dq > 0
        force = truth["M"] * ddq + np.where(
            pos,
            truth["Fv_plus"] * dq + truth["Fc_plus"],
            truth["Fv_minus"] * dq - truth["Fc_minus"],
        )
    rng = np.random.default_rng(1)
    force = force + rng.normal(0.0, 0.5, force.shape)
    q_meas = np.round(q / 5e-8) * 5e-8  # encoder quantisation as on the rig
    bag = tmp_path / "run"
    _write_bag(bag, t, q_meas, force * LEAD / (2 * math.pi), force / 35.0, skip=set(skip))
    recording = identify.read_bag(bag, lead=LEAD)
    kept = np.setdiff1d(np.arange(len(t)), np.asarray(skip, dtype=int))
    np.testing.assert_allclose(recording.t, 100.0 + t[kept], rtol=0, atol=1e-9)
    np.testing.assert_allclose(recording.force, force[kept], rtol=1e-9, atol=1e-9)
    result = identify.identify(recording)
    assert result["sample_period_s"] == pytest.approx(1e-3, rel=1e-6)
    _close(_values(result, model), truth, 0.01)


def test_trim_end_removes_edge_bias():
    """Without the one-sided differences at the end, noise-free data give the exact values."""
    t, q, dq, ddq = _trajectory()
    force = 80.0 * ddq + 150.0 * dq + 18.0 * np.sign(dq) - 2.0
    recording = identify.Recording(t=t, q=q, force=force)
    result = identify.identify(recording, identify.Preprocessing(trim_end=100))
    truth = {"M": 80.0, "Fv": 150.0, "Fc": 18.0, "offset": -2.0}
    _close(_values(result, "symmetric"), truth, 1e-4)


def _small_csv(path):
    """Write a short benchmark-format CSV of a synthetic rigid body, to run the CLI quickly."""
    t, q, dq, ddq = _trajectory(duration=8.0)
    force = 90.0 * ddq + 200.0 * dq + 20.0 * np.sign(dq) - 3.0
    data = np.column_stack([t, q, q, force / 35.0, force])
    np.savetxt(path, data, delimiter=",", header="t_s,q_ref_m,q_meas_m,u_V,force_N", comments="")
    return path


def test_json_schema(tmp_path, capsys):
    """``--json`` writes estimates, stds, relative error and condition number per model."""
    out = tmp_path / "result.json"
    status = identify.main(["--data", str(_small_csv(tmp_path / "d.csv")), "--json", str(out)])
    assert status == 0
    printed = capsys.readouterr().out
    assert "relative error" in printed and "Fc_minus" in printed
    result = json.loads(out.read_text(encoding="utf-8"))
    assert {"source", "samples", "sample_period_s", "preprocessing", "models"} <= set(result)
    assert set(result["models"]) == set(identify.MODELS)
    for model, names in identify.MODELS.items():
        fit = result["models"][model]
        assert list(fit["parameters"]) == list(names)
        for par in fit["parameters"].values():
            assert {"value", "std", "std_pct", "unit"} <= set(par)
            assert par["std"] >= 0.0
        for key in ("relative_error_pct", "condition_number", "sigma", "rows"):
            assert isinstance(fit[key], (int, float))
    assert result["models"]["symmetric"]["parameters"]["M"]["value"] == pytest.approx(
        90.0, rel=0.01
    )


def test_write_params_screw_units(tmp_path):
    """``--write-params`` gives a parameter file for controller and plant with the right signs.

    The asymmetric model (the default for the screw) takes the constant offset of -3 N into the
    per-direction Coulomb levels: 20 - 3 = 17 N forwards, 20 + 3 = 23 N backwards.
    """
    out = tmp_path / "friction.yaml"
    csv = _small_csv(tmp_path / "d.csv")
    assert identify.main(["--data", str(csv), "--write-params", str(out), "--lead", "0.004"]) == 0
    ratio = LEAD / (2 * math.pi)
    controller = load_params(out, "controller")
    assert controller["friction_model.ms_pos_init"] == pytest.approx(17.0 * ratio, rel=0.01)
    assert controller["friction_model.ms_neg_init"] == pytest.approx(-23.0 * ratio, rel=0.01)
    plant = load_params(out, "plant_sim")
    assert plant["friction.coulomb_pos"] == pytest.approx(17.0 * ratio, rel=0.01)
    assert plant["friction.coulomb_neg"] == pytest.approx(23.0 * ratio, rel=0.01)
    assert plant["friction.breakaway_pos"] == pytest.approx(plant["friction.coulomb_pos"])
    assert plant["friction.breakaway_neg"] == pytest.approx(plant["friction.coulomb_neg"])
    assert plant["friction.viscous"] == pytest.approx(200.0 * ratio**2, rel=0.01)


def test_write_params_symmetric_breakaway(tmp_path):
    """The symmetric model gives equal magnitudes; break-away scales with its ratio."""
    out = tmp_path / "friction.yaml"
    csv = _small_csv(tmp_path / "d.csv")
    args = ["--data", str(csv), "--write-params", str(out), "--param-model", "symmetric"]
    assert identify.main(args + ["--breakaway-ratio", "1.5"]) == 0
    ratio = LEAD / (2 * math.pi)
    controller = load_params(out, "controller")
    assert controller["friction_model.ms_pos_init"] == pytest.approx(30.0 * ratio, rel=0.01)
    assert controller["friction_model.ms_neg_init"] == pytest.approx(-30.0 * ratio, rel=0.01)
    plant = load_params(out, "plant_sim")
    assert plant["friction.coulomb_pos"] == pytest.approx(20.0 * ratio, rel=0.01)
    assert plant["friction.coulomb_neg"] == pytest.approx(20.0 * ratio, rel=0.01)
    assert plant["friction.breakaway_neg"] == pytest.approx(30.0 * ratio, rel=0.01)


def test_write_params_load_units(tmp_path):
    """``--units load`` writes the rig set in kg and N and leaves the forces unconverted."""
    out = tmp_path / "rig.yaml"
    csv = _small_csv(tmp_path / "d.csv")
    args = ["--data", str(csv), "--write-params", str(out), "--units", "load"]
    assert identify.main(args) == 0
    controller = load_params(out, "controller")
    assert controller["friction_model.ms_pos_init"] == pytest.approx(20.0, rel=0.01)
    assert controller["friction_model.ms_neg_init"] == pytest.approx(-20.0, rel=0.01)
    rig = load_params(out, "plant_sim")
    assert rig["rig.mass"] == pytest.approx(90.0, rel=0.01)
    assert rig["rig.viscous"] == pytest.approx(200.0, rel=0.01)
    assert rig["rig.coulomb_pos"] > 0 and rig["rig.coulomb_neg"] > 0
    assert rig["rig.offset"] == pytest.approx(-3.0, abs=0.1)


def test_missing_input_is_reported(tmp_path, capsys):
    """A missing file is an error message and exit status 2, not a traceback."""
    assert identify.main(["--data", str(tmp_path / "absent.csv")]) == 2
    assert "error" in capsys.readouterr().err
