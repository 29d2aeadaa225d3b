"""Acceptance tests of emps_rig_replay: the EMPS benchmark rig in our simulator, observer, LQG."""

import json
import math
import pathlib

import numpy as np
import pytest

from emps_control import compensation, identify, rig, rig_data, rig_params, rig_replay, rig_report
from emps_control.config import load_params

REPO = pathlib.Path(__file__).resolve().parents[1]
LEAD = 0.004   # m/rev, our drive's screw: the test bag is written in its screw units

FORCE_TARGET_PCT = 6.5      # the benchmark's own simulation: 5.848 %
POSITION_TARGET_PCT = 0.02  # the benchmark's own simulation: 0.0138 %
OBSERVER_TARGET_PCT = 10.0




@pytest.fixture(scope="module")
def record():
    """Path of the shipped DATA_EMPS.mat."""
    return identify.default_record()


@pytest.fixture(scope="module")
def data(record):
    """Read the benchmark recording."""
    return rig_data.read_record(record)


@pytest.fixture(scope="module")
def analysis(data):
    """Replay, observer check and LQG table on DATA_EMPS with the published parameters."""
    result, sim = rig.analyse(data, rig_params.load_rig_config(), lqg=True)
    return result, sim


def test_replay_force_and_position_errors(analysis):
    """The simulated rig reproduces the measured force and position as the benchmark does."""
    replay = analysis[0]["replay"]
    assert replay["force_error_pct"] <= FORCE_TARGET_PCT, replay
    assert replay["position_error_pct"] <= POSITION_TARGET_PCT, replay
    assert replay["position_error_raw_pct"] <= POSITION_TARGET_PCT, replay
    assert replay["delay_samples"] == 1


def test_replay_tracks_like_the_rig(analysis):
    """The simulated rig controller's tracking error matches the measured 0.578 mm RMS."""
    replay = analysis[0]["replay"]
    assert replay["tracking_rms_mm_measured"] == pytest.approx(rig_report.MEASURED_TRACKING_RMS_MM,
                                                               abs=5e-4)
    assert replay["tracking_rms_mm_simulated"] == pytest.approx(
        replay["tracking_rms_mm_measured"], rel=0.02)


def test_observer_matches_friction_model(analysis):
    """At constant velocity the observer's disturbance is the identified friction, within 10 %."""
    obs = analysis[0]["observer"]
    assert len(obs["phases"]) >= 24       # 3 speeds x 2 directions, 4 periods, some twice
    speeds = {round(abs(row["reference_velocity"]), 3) for row in obs["phases"]}
    assert speeds == {0.042, 0.083, 0.125}
    for name in ("symmetric", "asymmetric", "rig"):
        summary = obs["models"][name]
        assert summary["overall_error_pct"] <= OBSERVER_TARGET_PCT, (name, summary)
        assert summary["max_phase_error_pct"] <= OBSERVER_TARGET_PCT, (name, summary)
    assert 20.0 < obs["disturbance_bandwidth_hz"] < 200.0


def test_lqg_table_every_mode_stable(analysis):
    """Our LQG tracks the recorded reference on the simulated rig in every compensation mode."""
    lqg = analysis[0]["lqg"]
    assert set(lqg["modes"]) == set(compensation.NAMES)
    for mode, metrics in lqg["modes"].items():
        for key in ("rms_mm", "max_mm", "max_settled_mm", "u_max_V"):
            assert math.isfinite(metrics[key]), (mode, metrics)
        assert metrics["stable"], (mode, metrics)
        assert metrics["rms_mm"] < lqg["rig_controller_measured_rms_mm"], (mode, metrics)
        assert metrics["u_max_V"] <= 10.0 + 1e-12


def test_mapping_is_a_rigid_body():
    """A constant voltage from rest gives the analytic rigid-body motion with friction."""
    params = rig_params.RigParams.from_dict(rig_params.load_rig_config())
    sim = rig_params.rig_simulator(params, 0.0, 0.0)
    volts, steps = 1.0, 500
    for _ in range(steps):
        sim.step(volts)
    net = params.gain * volts - params.coulomb_pos - params.offset
    tau = params.mass / params.viscous
    t = steps * params.sample_period
    q = net / params.viscous * (t - tau * (1.0 - math.exp(-t / tau)))
    v = net / params.viscous * (1.0 - math.exp(-t / tau))
    truth = sim.truth()
    assert truth.carriage_position == pytest.approx(q, rel=1e-4)
    assert truth.carriage_velocity == pytest.approx(v, rel=1e-4)
    assert rig_params.plant_params(params).gear_ratio == pytest.approx(1.0)


def test_cli_json_and_plots(data, tmp_path, capsys):
    """``emps_rig_replay --data --lqg --json --plots`` reports and plots (on a 3 s excerpt CSV)."""
    excerpt = tmp_path / "excerpt.csv"
    columns = np.column_stack([data.t, data.q_ref, data.q, data.force])[:3000]
    np.savetxt(excerpt, columns, delimiter=",", header="t_s,q_ref_m,q_meas_m,force_N",
               comments="", fmt="%.17g")
    out, plots = tmp_path / "replay.json", tmp_path / "plots"
    status = rig.main(["--data", str(excerpt), "--lqg", "--json", str(out),
                       "--plots", str(plots)])
    assert status == 0
    printed = capsys.readouterr().out
    assert "force error" in printed and "switched" in printed
    result = json.loads(out.read_text(encoding="utf-8"))
    assert result["samples"] == 3000
    assert result["replay"]["force_error_pct"] <= FORCE_TARGET_PCT
    assert result["plant_mapping"]["screw.lead"] == pytest.approx(2 * math.pi)
    assert set(result["lqg"]["modes"]) == set(compensation.NAMES)
    assert result["observer"]["phases"]
    for name in ("rig_replay.png", "rig_observer.png", "rig_lqg.png"):
        assert (plots / name).stat().st_size > 0


def _write_bag(path, t, q, motor_force, q_ref, t0=50.0):
    """Write our recorder's ``ground_truth`` and ``reference`` topics (rosbag2 v9, MCAP).

    The carriage position and the motor force are expressed in our drive's screw units
    (``LEAD``): screw angle ``q / i``, motor torque ``F * i``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    joint_state = store.types["sensor_msgs/msg/JointState"]
    trajectory = store.types["trajectory_msgs/msg/JointTrajectory"]
    point = store.types["trajectory_msgs/msg/JointTrajectoryPoint"]
    header = store.types["std_msgs/msg/Header"]
    stamp_type = store.types["builtin_interfaces/msg/Time"]
    duration = store.types["builtin_interfaces/msg/Duration"]
    ratio = LEAD / (2 * math.pi)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        truth = writer.add_connection("/ground_truth", joint_state.__msgtype__, typestore=store)
        ref = writer.add_connection("/reference", trajectory.__msgtype__, typestore=store)
        for k, tk in enumerate(t):
            ns = int(round((t0 + tk) * 1e9))
            head = header(stamp=stamp_type(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
            msg = joint_state(
                header=head, name=["motor", "screw", "carriage"],
                position=np.array([q[k] / ratio, q[k] / ratio, q[k]]), velocity=np.zeros(3),
                effort=np.array([motor_force[k] * ratio, 0.0, 0.0]))
            writer.write(truth, ns, store.serialize_cdr(msg, joint_state.__msgtype__))
            pts = [point(positions=np.array([q_ref[k]]), velocities=np.zeros(1),
                         accelerations=np.zeros(1), effort=np.zeros(0),
                         time_from_start=duration(sec=0, nanosec=0))]
            msg = trajectory(header=head, joint_names=["carriage"], points=pts)
            writer.write(ref, ns, store.serialize_cdr(msg, trajectory.__msgtype__))


def test_bag_identify_then_replay(data, tmp_path):
    """A bag of the simulated rig gives, via emps_identify --bag, parameters that replay.

    The first 7 s of the reference (every speed, both directions) drive the simulated rig; its
    ground truth goes into a bag in our screw units; ``emps_identify --bag --units load``
    recovers the rig; ``emps_rig_replay --params`` with that file meets the targets on
    DATA_EMPS and replays the bag itself.
    """
    params = rig_params.RigParams.from_dict(rig_params.load_rig_config())
    n = 7000
    short = rig_data.RigData(t=data.t[:n], q_ref=data.q_ref[:n], q=data.q[:n], force=data.force[:n],
                        sample_period=data.sample_period, source="first 7 s")
    sim = rig_replay.replay(params, short)
    bag = tmp_path / "rig_bag"
    _write_bag(bag, short.t, sim["q_true"], sim["motor_force"], short.q_ref)

    out = tmp_path / "identified.yaml"
    args = ["--bag", str(bag), "--lead", str(LEAD), "--write-params", str(out), "--units", "load"]
    assert identify.main(args) == 0
    identified = load_params(out, "plant_sim")
    assert identified["rig.mass"] == pytest.approx(params.mass, rel=0.01)
    assert identified["rig.viscous"] == pytest.approx(params.viscous, rel=0.05)
    assert identified["rig.coulomb_pos"] == pytest.approx(params.coulomb_pos, rel=0.05)
    assert identified["rig.offset"] == pytest.approx(params.offset, abs=0.5)

    flat = rig_params.load_rig_config([out])
    assert flat["rig.mass"] == identified["rig.mass"]
    assert flat["lqg.friction_model.ms_pos_init"] == pytest.approx(identified["rig.coulomb_pos"])

    report = tmp_path / "replay.json"
    assert rig.main(["--params", str(out), "--no-observer",   # the shipped record
                     "--json", str(report)]) == 0
    replay = json.loads(report.read_text(encoding="utf-8"))["replay"]
    assert replay["force_error_pct"] <= FORCE_TARGET_PCT, replay
    assert replay["position_error_pct"] <= POSITION_TARGET_PCT, replay

    assert rig.main(["--bag", str(bag), "--lead", str(LEAD), "--params", str(out),
                     "--no-observer", "--json", str(report)]) == 0
    replay = json.loads(report.read_text(encoding="utf-8"))["replay"]
    assert replay["position_error_raw_pct"] <= 0.001, replay   # its own model, identified
    assert replay["force_error_pct"] <= 1.0, replay


def test_params_file_without_rig_keys_is_an_error(tmp_path, capsys):
    """A screw-unit parameter file is refused with a message, not silently ignored."""
    path = tmp_path / "screw.yaml"
    path.write_text("plant_sim:\n  ros__parameters:\n    friction:\n      viscous: 1.0e-4\n",
                    encoding="utf-8")
    with pytest.raises(ValueError, match="no rig parameters"):
        rig_params.load_rig_config([path])
    path.write_text("rig:\n  ros__parameters:\n    rig:\n      masss: 1.0\n", encoding="utf-8")
    with pytest.raises(ValueError, match="unknown rig parameter"):
        rig_params.load_rig_config([path])
    # ... as a misspelt rig.* key of what emps_identify writes under plant_sim.
    path.write_text("plant_sim:\n  ros__parameters:\n    rig:\n      masss: 1.0\n",
                    encoding="utf-8")
    with pytest.raises(ValueError, match=r"unknown rig parameter\(s\): rig\.masss$"):
        rig_params.load_rig_config([path])
    assert rig.main(["--data", str(tmp_path / "absent.csv")]) == 2
    assert "error" in capsys.readouterr().err


def test_rig_params_are_validated():
    """Physically meaningless rig parameters are refused with the parameter's name."""
    flat = rig_params.load_rig_config()
    for key, value in (("rig.mass", -1.0), ("drive.gain", 0.0), ("controller.delay_samples", -1),
                       ("simulator.coupling_resonance_hz", 100.0)):
        with pytest.raises(ValueError, match=key.split(".")[-1]):
            rig_params.RigParams.from_dict({**flat, key: value})
