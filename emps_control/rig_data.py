"""A rig recording on a uniform grid (benchmark record or our bag) and its derived signals."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import scipy.io
import scipy.signal

from . import identify
from .bag_reader import read_series


@dataclasses.dataclass(frozen=True)
class RigData:
    """A rig recording on a uniform grid: time, reference and measured position, force.

    ``force_kind`` says what the force of sample k is: ``"command"`` the controller output
    ``gtau * vir(k)`` (benchmark CSV), ``"state"`` the force acting just before the sample
    instant (the motor torque of our ``ground_truth`` topic).
    """

    t: np.ndarray
    q_ref: np.ndarray
    q: np.ndarray
    force: np.ndarray
    sample_period: float
    source: str = ""
    force_kind: str = "command"


def _uniform(recording: identify.Recording, q_ref_t: np.ndarray, q_ref: np.ndarray,
             force_kind: str) -> RigData:
    """Put a recording and its reference (on its own time base) onto one uniform grid."""
    uniform, period = identify.sample_period(recording)
    return RigData(t=uniform.t, q_ref=np.interp(uniform.t, q_ref_t, q_ref), q=uniform.q,
                   force=uniform.force, sample_period=period, source=recording.source,
                   force_kind=force_kind)


def read_mat(path: str | pathlib.Path) -> RigData:
    """Read the benchmark's ``DATA_EMPS.mat``: ``identify.read_mat`` plus the reference ``qg``."""
    recording = identify.read_mat(path)
    mat = scipy.io.loadmat(str(path), variable_names=["qg"])
    if "qg" not in mat:
        raise ValueError(f"{path}: missing variable qg")
    return _uniform(recording, recording.t, mat["qg"].ravel(), "command")


def read_record(path: str | pathlib.Path) -> RigData:
    """Read a benchmark record: the original ``.mat`` or a CSV (see :func:`read_csv`)."""
    return read_mat(path) if str(path).endswith(".mat") else read_csv(path)


def read_csv(path: str | pathlib.Path) -> RigData:
    """Read a benchmark CSV: ``identify.read_csv`` plus the reference column ``q_ref_m``."""
    recording = identify.read_csv(path)
    with open(path, encoding="utf-8") as handle:
        header = [name.strip() for name in handle.readline().split(",")]
    if "q_ref_m" not in header:
        raise ValueError(f"{path}: missing column q_ref_m")
    q_ref = np.loadtxt(path, delimiter=",", skiprows=1, usecols=[header.index("q_ref_m")],
                       ndmin=1)
    return _uniform(recording, recording.t, q_ref, "command")


def reference_fields(msg) -> dict | None:
    """Position of joint ``carriage`` (else the first) at the first point of a reference message."""
    if not msg.points:
        return None
    names = list(msg.joint_names)
    index = names.index("carriage") if "carriage" in names else 0
    return {"q_ref": float(msg.points[0].positions[index])}


def read_bag(path: str | pathlib.Path, lead: float = identify.DEFAULT_LEAD,
             topic: str = "ground_truth", reference_topic: str = "reference") -> RigData:
    """Read our recorder's bag: ``ground_truth`` as ``identify.read_bag``, ``reference`` too.

    The reference position is the first point of each ``trajectory_msgs/JointTrajectory``
    (joint ``carriage``), at its header stamp (the log time if the stamps are unset).
    """
    series = read_series(path, {topic: identify.ground_truth_fields,
                                reference_topic: reference_fields})
    recording = identify.recording_from_series(series[topic], lead, str(path))
    reference = series[reference_topic]
    if not len(reference):
        raise ValueError(f"{path}: topic '{reference_topic}' holds no reference points")
    t_ref = identify.series_time(reference)
    order = np.argsort(t_ref, kind="stable")
    return _uniform(recording, t_ref[order], reference["q_ref"][order], "state")


def reference_derivatives(q_ref: np.ndarray, period: float):
    """Velocity, acceleration and mean jerk of a sampled reference (central differences).

    Exact for the benchmark's piecewise-quadratic reference away from the switching samples;
    accelerations below 1e-6 m/s^2 (rounding noise) are set to zero. The jerk is the mean
    over [t, t+Ts], ``(a(k+1) - a(k)) / Ts``, as our reference samples define it.
    """
    q_ref = np.asarray(q_ref, dtype=float)
    v = identify.central_difference(q_ref, period)
    a = np.empty_like(q_ref)
    a[1:-1] = (q_ref[2:] - 2.0 * q_ref[1:-1] + q_ref[:-2]) / period**2
    a[0], a[-1] = a[1], a[-2]
    a[np.abs(a) < 1e-6] = 0.0
    jerk = np.zeros_like(q_ref)
    jerk[:-1] = np.diff(a) / period
    return v, a, jerk


def initial_velocity(data: RigData) -> float:
    """Velocity at the first sample from the first two measured positions (m/s)."""
    return float((data.q[1] - data.q[0]) / data.sample_period)


def filtered_motion(data: RigData, options: identify.Preprocessing = identify.Preprocessing()):
    """Measured position and velocity as the benchmark filters them (Butterworth, diffcent)."""
    b, a = scipy.signal.butter(options.order, options.cutoff_hz * 2.0 * data.sample_period)
    q_f = identify.filtfilt_matlab(b, a, data.q)
    return q_f, identify.central_difference(q_f, data.sample_period)


def relative_error(sim: np.ndarray, meas: np.ndarray) -> float:
    """Relative error ``100 * norm(sim - meas) / norm(meas)`` in %."""
    return float(100.0 * np.linalg.norm(sim - meas) / np.linalg.norm(meas))
