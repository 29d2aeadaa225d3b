"""The EMPS benchmark rig in our plant simulator, our observer on its signals, our LQG on it.

Three checks of the project against a real machine (``emps_rig_replay``):

1. **Replay.** The rigid rig (``config/rig.yaml``) is simulated by our :class:`PlantSimulator`
   in closed loop with the rig's own controller, driven by the recorded reference, and the
   simulated force and position are compared with the measured ones.
2. **Observer.** A rigid disturbance observer of our controller's kind runs on the measured
   force and position; in the constant-velocity phases its disturbance estimate is compared
   with the identified friction models (IDIM-LS of the same recording, :mod:`identify`).
3. **LQG** (``--lqg``). Our controller (:mod:`design`, :class:`Controller`) with each
   compensation mode tracks the recorded reference on the simulated rig.

Mapping of the rigid rig onto the two-mass plant
------------------------------------------------
``screw.lead = 2 pi`` m, so ``i = 1`` m/rad: screw and motor angles are metres, torques are
newtons, ``N m s/rad`` is ``N s/m`` and the load-side parameters go in unconverted
(``friction.viscous = Fv``, ``friction.coulomb_* = Fc``, ``amplifier.gain = gtau`` N/V,
``encoder.resolution`` = the data's 0.05 um). The mass ``M`` is split: a share
``motor_mass_fraction`` (1 %) on the motor side, the rest on the load side (a token
``screw.inertia`` of 1e-9 and the carriage), coupled by a spring of stiffness ``w^2 mu``
(``mu`` the reduced mass) that puts the coupling mode at ``coupling_resonance_hz`` = 5 kHz, ten
times the 500 Hz Nyquist frequency, with damping ratio 0.7. Below a few hundred hertz this is
the rigid body ``M q'' = F - friction - offset`` to within ``(f / 5 kHz)^2``; the simulator
discretises exactly (matrix exponential), so the stiff mode costs no accuracy: moving the
resonance anywhere from 2 to 20 kHz, putting 0.1 % or half of M on the motor, or taking 1, 10
or 50 internal steps changes the replay's force error by less than 0.001 points. The current
loop gets a 1e-5 s time constant (it must be > 0), so the force follows the drive voltage at
once. The rig gives no stiction data: break-away = Coulomb, no
Stribeck curve. The benchmark's ``offset`` enters exactly like a constant resisting load force,
``F_l = offset`` (``u_pd = M_fr + F_l i`` opposes positive motion, ARCHITECTURE.md): the
offset of -3.16 N pushes towards positive positions. There is no tacho on the rig: the tacho
of the mapped plant is ideal and unused.

The rig's controller and the delay
----------------------------------
``vir(k) = kp kv (q_ref(k) - q(k)) - kv dq_f(k)``, ``dq_f(k) = (q_f(k) - q_f(k-1)) / dt``,
``q_f(k) = (q(k) + q(k-1)) / 2`` from the quantised position (the measured ``u_V`` obeys this
law to 0.24 %). As in the benchmark's simulation, ``vir`` passes a one-sample delay, the
+-10 V saturation and ``gtau``. The benchmark's errors (its ``Simulation_EMPS.m``) are
taken from sample 50 on, the position against the Butterworth-filtered measurement (4th
order, 100 Hz, forward-backward) and the force as ``gtau * vir_s``; reading ``vir_s`` as the
signal the plant gets, after the delay, is what reproduces the published 5.848 % (we get
5.90 %, and the velocity error 0.232 % against the published 0.229 %; against the undelayed
controller output the force error is 7.10 %). The data
themselves favour no extra delay (an IDIM-LS fit with the force shifted by -0.25 to -0.5
samples fits best, 3.95 % against 4.08 %); ``--delay 0`` gives a force error of 4.58 %. The
simulation starts at the measured initial position with the velocity of the first two
samples; the controller's memory is extrapolated with that velocity and the delay holds the
first measured ``vir``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import pathlib
import sys
import warnings

import control
import numpy as np
import scipy.io
import scipy.linalg
import scipy.signal

from emps_plant_sim.params import PlantParams
from emps_plant_sim.simulator import PlantSimulator

from . import compensation as comp
from . import identify
from .config import load_config, load_params
from .controller import Controller
from .design import FEEDBACK_STATES, Design, DesignSettings, design, kalman_gain, participation
from .friction_model import FrictionModel, FrictionModelParams
from .reference import ReferenceSample

NODE = "rig"
"""Node name of ``config/rig.yaml``."""

PUBLISHED = {"force_error_pct": 5.848, "position_error_pct": 0.013752,
             "velocity_error_pct": 0.22911}
"""The benchmark's own closed-loop simulation errors on DATA_EMPS (params.json)."""

MEASURED_TRACKING_RMS_MM = 0.578
"""RMS of ``q_ref - q_meas`` of the rig's own controller on DATA_EMPS (README)."""

LQG_ERROR_BOUND = 1e-3
"""m: a mode counts as stable if its tracking error stays finite and below this after start."""

SETTLE_TIME = 0.1
"""s, initial transient left out of ``max_settled_mm`` (the record starts 0.1 mm behind)."""

_SCREW_INERTIA = 1e-9  # kg (i = 1): token load-side inertia, the carriage carries the rest

_RIG_FIELDS = {
    "rig.mass": "mass", "rig.viscous": "viscous", "rig.coulomb_pos": "coulomb_pos",
    "rig.coulomb_neg": "coulomb_neg", "rig.offset": "offset", "drive.gain": "gain",
    "drive.saturation": "saturation", "drive.sample_period": "sample_period",
    "drive.encoder_resolution": "encoder_resolution", "controller.kp": "kp",
    "controller.kv": "kv", "controller.delay_samples": "delay_samples",
    "simulator.motor_mass_fraction": "motor_mass_fraction",
    "simulator.coupling_resonance_hz": "coupling_resonance_hz",
    "simulator.coupling_damping_ratio": "coupling_damping_ratio",
    "simulator.current_loop_time_constant": "current_loop_time_constant",
    "simulator.internal_steps": "internal_steps",
}
_INTEGERS = ("controller.delay_samples", "simulator.internal_steps")
_MAY_BE_NEGATIVE = ("rig.offset",)
_MAY_BE_ZERO = ("rig.viscous", "rig.coulomb_pos", "rig.coulomb_neg", "controller.delay_samples")
_BREAKAWAY_KEYS = ("friction_model.ms_pos_init", "friction_model.ms_neg_init")


# ------------------------------------------------------------------------------ parameters
@dataclasses.dataclass(frozen=True)
class RigParams:
    """Rigid rig on the load side (kg, N, N s/m, V, s, m) and its simulator mapping."""

    mass: float
    viscous: float
    coulomb_pos: float
    coulomb_neg: float
    offset: float
    gain: float
    saturation: float
    sample_period: float
    encoder_resolution: float
    kp: float
    kv: float
    delay_samples: int
    motor_mass_fraction: float
    coupling_resonance_hz: float
    coupling_damping_ratio: float
    current_loop_time_constant: float
    internal_steps: int

    @classmethod
    def from_dict(cls, flat: dict) -> "RigParams":
        """Build from the flat ``rig`` parameters (``rig.mass`` ...), validating each."""
        values = {}
        for name, field in _RIG_FIELDS.items():
            if name not in flat:
                raise ValueError(f"rig parameter '{name}' is missing")
            value = flat[name]
            if name in _INTEGERS:
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise ValueError(f"rig parameter '{name}' = {value!r}: must be an integer >= 0")
                if name == "simulator.internal_steps" and value < 1:
                    raise ValueError(f"rig parameter '{name}' = {value!r}: must be >= 1")
                values[field] = value
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ValueError(f"rig parameter '{name}' = {value!r}: must be a finite number")
            if name not in _MAY_BE_NEGATIVE and value < 0 \
                    or name not in _MAY_BE_NEGATIVE + _MAY_BE_ZERO and value == 0:
                rule = ">= 0" if name in _MAY_BE_ZERO else "> 0"
                raise ValueError(f"rig parameter '{name}' = {value!r}: must be {rule}")
            values[field] = float(value)
        if values["motor_mass_fraction"] >= 1.0:
            raise ValueError("rig parameter 'simulator.motor_mass_fraction' must be < 1")
        if values["coupling_resonance_hz"] <= 2.0 / values["sample_period"]:
            raise ValueError("rig parameter 'simulator.coupling_resonance_hz' must lie well "
                             "above the Nyquist frequency (> 2 / sample_period) to be rigid")
        return cls(**values)

    def friction(self, velocity):
        """Friction plus offset of the rig's model at ``velocity`` (N, arrays allowed)."""
        v = np.asarray(velocity, dtype=float)
        coulomb = np.where(v > 0, self.coulomb_pos, np.where(v < 0, -self.coulomb_neg, 0.0))
        return self.viscous * v + coulomb + self.offset


def load_rig_config(params_files=()) -> dict:
    """Flat ``config/rig.yaml`` parameters, updated by identified parameter files.

    A file may hold a ``rig`` section with the keys of ``config/rig.yaml``, or be what
    ``emps_identify --write-params FILE --units load`` writes: ``rig.*`` keys under
    ``plant_sim`` and the break-away levels ``friction_model.ms_*_init`` under ``controller``
    (these become the LQG friction model's initial levels).
    """
    flat = load_config("rig", NODE)
    known = set(flat) | {f"lqg.{k}" for k in _BREAKAWAY_KEYS}
    for path in params_files or ():
        found = {}
        own = load_params(path, NODE)
        unknown = sorted(set(own) - known)
        if unknown:
            raise ValueError(f"{path}: unknown rig parameter(s): {', '.join(unknown)}")
        found.update(own)
        identified = {k: v for k, v in load_params(path, "plant_sim").items()
                      if k.startswith("rig.")}
        unknown = sorted(set(identified) - known)
        if unknown:
            raise ValueError(f"{path}: unknown rig parameter(s): {', '.join(unknown)}")
        found.update(identified)
        if identified:
            controller = load_params(path, "controller")
            found.update({f"lqg.{k}": controller[k] for k in _BREAKAWAY_KEYS if k in controller})
        if not found:
            raise ValueError(f"{path}: no rig parameters (a 'rig' section, or rig.* under "
                             "plant_sim as written by emps_identify --units load)")
        flat.update(found)
    return flat


def plant_params(rig: RigParams) -> PlantParams:
    """Map the rigid rig onto parameters of our two-mass plant (see the module docstring)."""
    jm = rig.motor_mass_fraction * rig.mass
    jl = rig.mass - jm
    mu = jm * jl / rig.mass
    w = 2.0 * math.pi * rig.coupling_resonance_hz
    return PlantParams.from_dict({
        "sample_period": rig.sample_period,
        "internal_step": rig.sample_period / rig.internal_steps,
        "seed": 0,
        "amplifier.gain": rig.gain,
        "amplifier.saturation": rig.saturation,
        "amplifier.current_loop_time_constant": rig.current_loop_time_constant,
        "amplifier.command_delay": 0.0,     # the rig's controller delays its output itself
        "motor.inertia": jm,
        "coupling.stiffness": w * w * mu,
        "coupling.damping": 2.0 * rig.coupling_damping_ratio * w * mu,
        "screw.inertia": _SCREW_INERTIA,
        "screw.lead": 2.0 * math.pi,
        "carriage.mass": jl - _SCREW_INERTIA,
        "friction.coulomb_pos": rig.coulomb_pos,
        "friction.coulomb_neg": rig.coulomb_neg,
        "friction.breakaway_pos": rig.coulomb_pos,
        "friction.breakaway_neg": rig.coulomb_neg,
        "friction.viscous": rig.viscous,
        "friction.stribeck_velocity": 0.0,
        "friction_wheel.engaged": False,
        "friction_wheel.coulomb": 0.0,
        "friction_wheel.breakaway": 0.0,
        "friction_wheel.viscous": 0.0,
        "tacho.gain": 1.0,
        "tacho.noise_std": 0.0,
        "tacho.offset": 0.0,
        "tacho.adc_bits": 0,
        "tacho.adc_range": 10.0,
        "encoder.resolution": rig.encoder_resolution,
    })


def rig_simulator(rig: RigParams, position: float, velocity: float,
                  force: float = 0.0) -> PlantSimulator:
    """Build a simulator of the rig at ``position`` (m), moving at ``velocity`` (m/s).

    The plant starts sliding in the direction of a non-zero velocity (sticking at zero), with
    the motor force state at ``force`` (N) and the offset as the load force.
    """
    sim = PlantSimulator(plant_params(rig))
    sim.load_force = rig.offset
    sim.set_state([force, position, velocity, position, velocity], int(np.sign(velocity)))
    return sim


# ------------------------------------------------------------------------------ data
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


def read_bag(path: str | pathlib.Path, lead: float = identify.DEFAULT_LEAD,
             topic: str = "ground_truth", reference_topic: str = "reference") -> RigData:
    """Read our recorder's bag: ``ground_truth`` as ``identify.read_bag``, ``reference`` too.

    The reference position is the first point of each ``trajectory_msgs/JointTrajectory``
    (joint ``carriage``), at its header stamp (the log time if the stamps are unset).
    """
    recording = identify.read_bag(path, lead=lead, topic=topic)
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    reader = AnyReader([pathlib.Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY))
    reader.open()
    stamps, log_times, positions = [], [], []
    try:
        connections = [c for c in reader.connections
                       if c.topic.rstrip("/").rsplit("/", 1)[-1] == reference_topic]
        if not connections:
            raise ValueError(f"{path}: no topic '{reference_topic}' in the bag")
        for connection, log_time, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            if not msg.points:
                continue
            names = list(msg.joint_names)
            index = names.index("carriage") if "carriage" in names else 0
            stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
            log_times.append(1e-9 * log_time)
            positions.append(float(msg.points[0].positions[index]))
    finally:
        reader.close()
    if not positions:
        raise ValueError(f"{path}: topic '{reference_topic}' holds no reference points")
    t_ref = np.asarray(stamps if len(set(stamps)) > 1 else log_times)
    order = np.argsort(t_ref, kind="stable")
    return _uniform(recording, t_ref[order], np.asarray(positions)[order], "state")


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


def _filtered(data: RigData, options: identify.Preprocessing = identify.Preprocessing()):
    """Measured position and velocity as the benchmark filters them (Butterworth, diffcent)."""
    b, a = scipy.signal.butter(options.order, options.cutoff_hz * 2.0 * data.sample_period)
    q_f = identify.filtfilt_matlab(b, a, data.q)
    return q_f, identify.central_difference(q_f, data.sample_period)


def _rel(sim: np.ndarray, meas: np.ndarray) -> float:
    """Relative error ``100 * norm(sim - meas) / norm(meas)`` in %."""
    return float(100.0 * np.linalg.norm(sim - meas) / np.linalg.norm(meas))


# ------------------------------------------------------------------------------ 1. replay
def replay(rig: RigParams, data: RigData, delay: int | None = None) -> dict:
    """Simulate the rig with its own controller, driven by the recorded reference.

    Per sample ``k``: ``q`` the quantised position the controller reads, ``q_true`` and
    ``v_true`` the plant's, ``motor_force`` the force state at the sample instant (the one
    of the previous sample period), ``vir`` the controller output and ``u_applied`` the
    delayed, saturated voltage held over [k, k+1); ``force = gain * u_applied``.
    """
    delay = rig.delay_samples if delay is None else int(delay)
    ts, n = data.sample_period, len(data.t)
    q0, v0 = float(data.q[0]), initial_velocity(data)
    vir0 = float(data.force[0]) / rig.gain
    sim = rig_simulator(rig, q0, v0, force=rig.gain * vir0)
    line = collections.deque([vir0] * delay)
    q_f_prev = q0 - 1.5 * v0 * ts          # (q(-1) + q(-2)) / 2 extrapolated
    q_prev = q0 - v0 * ts
    out = {k: np.empty(n) for k in ("q", "q_true", "v_true", "motor_force", "vir", "u_applied")}
    kpkv, kv, sat, q_ref = rig.kp * rig.kv, rig.kv, rig.saturation, data.q_ref
    for k in range(n):
        q = q0 if k == 0 else sim.measure().carriage_position
        q_f = 0.5 * q + 0.5 * q_prev
        vir = kpkv * (q_ref[k] - q) - kv * (q_f - q_f_prev) / ts
        q_prev, q_f_prev = q, q_f
        line.append(vir)
        u = min(max(line.popleft(), -sat), sat)
        x = sim.x
        out["q"][k], out["q_true"][k], out["v_true"][k] = q, x[3], x[4]   # i = 1 m/rad
        out["motor_force"][k] = x[0]     # what our ground_truth topic would carry at k
        out["vir"][k], out["u_applied"][k] = vir, u
        sim.step(u)
    out["force"] = rig.gain * out["u_applied"]
    out["delay_samples"] = delay
    return out


def replay_errors(rig: RigParams, data: RigData, sim: dict,
                  options: identify.Preprocessing = identify.Preprocessing()) -> dict:
    """Relative errors of the simulation against the measurement (%), and tracking errors.

    ``force``, ``position``, ``velocity``: the benchmark's definitions (module docstring),
    from sample ``border`` (50) on; a recording whose force is the force state at the sample
    (our bags) is compared with the simulated force state instead. ``*_raw``: every sample,
    quantised simulated position against the raw measurement, and the undelayed controller
    output against the force.
    """
    q_f, dq_f = _filtered(data, options)
    force = sim["force"] if data.force_kind == "command" else sim["motor_force"]
    keep = slice(max(options.border - 1, 0), None)
    error_sim = data.q_ref - sim["q"]
    error_meas = data.q_ref - data.q
    return {
        "force_error_pct": _rel(force[keep], data.force[keep]),
        "position_error_pct": _rel(sim["q_true"][keep], q_f[keep]),
        "velocity_error_pct": _rel(sim["v_true"][keep], dq_f[keep]),
        "position_error_raw_pct": _rel(sim["q"], data.q),
        "controller_output_error_pct": _rel(rig.gain * sim["vir"], data.force),
        "position_difference_rms_um": float(1e6 * np.sqrt(np.mean((sim["q"] - data.q) ** 2))),
        "position_difference_max_um": float(1e6 * np.max(np.abs(sim["q"] - data.q))),
        "tracking_rms_mm_simulated": float(1e3 * np.sqrt(np.mean(error_sim**2))),
        "tracking_max_mm_simulated": float(1e3 * np.max(np.abs(error_sim))),
        "tracking_rms_mm_measured": float(1e3 * np.sqrt(np.mean(error_meas**2))),
        "tracking_max_mm_measured": float(1e3 * np.max(np.abs(error_meas))),
        "delay_samples": int(sim["delay_samples"]),
        "border": options.border,
    }


# ------------------------------------------------------------------------------ 2. observer
@dataclasses.dataclass(frozen=True)
class RigidObserver:
    """Discrete rigid-body observer ``x = [q, q', x_d]`` in current-estimator form.

    ``M q'' = F - x_d`` with an integrator disturbance ``x_d`` (N, opposing positive motion
    like our ``u_pd``); input the motor force ``F``, measurement ``q``. ``gain`` is the
    current-estimator gain ``M = P C^T (C P C^T + R)^-1`` of ``design.kalman_gain``.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    gain: np.ndarray
    poles: np.ndarray
    disturbance_pole: float
    sample_period: float

    def disturbance_bandwidth_hz(self) -> float:
        """Equivalent continuous-time frequency of the disturbance mode."""
        return abs(math.log(abs(self.disturbance_pole))) / self.sample_period / (2 * math.pi)

    def run(self, q: np.ndarray, force: np.ndarray, x0, input_delay: int = 0) -> np.ndarray:
        """Corrected estimates of every sample; ``force[k - input_delay]`` acts over [k, k+1)."""
        x = np.array(x0, dtype=float)
        phi, gam, gain = self.Phi, self.Gamma, self.gain
        out = np.empty((len(q), 3))
        for k in range(len(q)):
            x = x + gain * (q[k] - x[0])
            out[k] = x
            x = phi @ x + gam * force[max(k - input_delay, 0)]
        return out


def design_rigid_observer(mass: float, sample_period: float, force_noise: float,
                          disturbance_noise: float, encoder_noise: float) -> RigidObserver:
    """LQE (python-control ``c2d``, ``dlqe``) of the rigid plant with integrator disturbance.

    Zero-order-held noise enters as a force (N) and as the rate of the disturbance (N/s);
    ``encoder_noise`` (m) is the position measurement noise.
    """
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0 / mass], [0.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.0], [1.0 / mass, 1.0 / mass, 0.0], [0.0, 0.0, 1.0]])
    c = np.array([[1.0, 0.0, 0.0]])
    disc = control.c2d(control.ss(a, b, c, np.zeros((1, 3))), sample_period, method="zoh")
    phi, gam = np.asarray(disc.A), np.asarray(disc.B)
    qn = np.diag([force_noise**2, disturbance_noise**2])
    gain = kalman_gain(phi, gam[:, 1:], c, qn, np.array([[encoder_noise**2]]))
    poles, _, part = participation(phi - phi @ gain @ c, 2)
    z_d = poles[int(np.argmax(part))]
    return RigidObserver(Phi=phi, Gamma=gam[:, 0].copy(), C=c, gain=gain[:, 0].copy(),
                         poles=poles, disturbance_pole=float(abs(z_d)),
                         sample_period=sample_period)


def constant_velocity_phases(t, v_ref, a_ref, min_velocity, max_acceleration, settle,
                             end_margin) -> list[tuple[int, int]]:
    """Index ranges ``[start, stop)`` of constant reference velocity, transitions left out."""
    steady = (np.abs(a_ref) <= max_acceleration) & (np.abs(v_ref) > min_velocity)
    edges = np.diff(np.concatenate([[0], steady.astype(int), [0]]))
    phases = []
    for first, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        start = int(np.searchsorted(t, t[first] + settle - 1e-9))
        end = int(np.searchsorted(t, t[stop - 1] - end_margin + 1e-9, side="right"))
        if end - start >= 10:
            phases.append((start, end))
    return phases


def identify_models(data: RigData,
                    options: identify.Preprocessing = identify.Preprocessing()) -> dict:
    """IDIM-LS fits of the recording (as ``identify.identify``), parameter values per model.

    A model the recording cannot determine (a singular regressor, e.g. motion in one
    direction only for the asymmetric model) is left out.
    """
    recording = identify.Recording(t=data.t, q=data.q, force=data.force, source=data.source)
    dq, ddq, force, _ = identify.preprocess(recording, options)
    y = identify.decimate_matlab(force, options.decimation)
    fits = {}
    for model, names in identify.MODELS.items():
        w_full = identify.regressor(model, dq, ddq)
        w = np.column_stack([identify.decimate_matlab(w_full[:, k], options.decimation)
                             for k in range(w_full.shape[1])])
        try:
            fit = identify.least_squares(w, y, names)
        except np.linalg.LinAlgError:
            continue
        fits[model] = {k: v["value"] for k, v in fit["parameters"].items()}
    return fits


def _model_functions(rig: RigParams, identified: dict) -> dict:
    """Friction-plus-offset models to compare with: the rig's and the identified ones."""
    models = {"rig": rig.friction}
    if "symmetric" in identified:
        sym = identified["symmetric"]
        models["symmetric"] = lambda v: sym["Fv"] * v + sym["Fc"] * np.sign(v) + sym["offset"]
    if "asymmetric" in identified:
        asy = identified["asymmetric"]
        models["asymmetric"] = lambda v: np.where(
            v > 0, asy["Fv_plus"] * v + asy["Fc_plus"],
            np.where(v < 0, asy["Fv_minus"] * v - asy["Fc_minus"], 0.0))
    return models


def observer_check(rig: RigParams, data: RigData, flat: dict) -> dict:
    """Run the rigid observer over the recording; compare it with the friction models.

    Per constant-velocity phase: the mean disturbance estimate against the mean of each model
    evaluated at the measured (Butterworth-filtered, differentiated) velocity; ``overall`` is
    ``norm(estimates - models) / norm(models)`` over the phase means, in %.
    """
    obs_cfg = {k[len("observer."):]: v for k, v in flat.items() if k.startswith("observer.")}
    observer = design_rigid_observer(rig.mass, data.sample_period, obs_cfg["force_noise"],
                                     obs_cfg["disturbance_noise"], obs_cfg["encoder_noise"])
    _, velocity = _filtered(data)
    v0 = float(velocity[0])
    x0 = [float(data.q[0]), v0, float(rig.friction(v0))]
    estimate = observer.run(data.q, data.force, x0, int(obs_cfg["input_delay_samples"]))
    identified = identify_models(data)
    models = _model_functions(rig, identified)
    v_ref, a_ref, _ = reference_derivatives(data.q_ref, data.sample_period)
    phases = constant_velocity_phases(
        data.t, v_ref, a_ref, obs_cfg["phase_min_velocity"], obs_cfg["phase_max_acceleration"],
        obs_cfg["phase_settle"], obs_cfg["phase_end_margin"])
    rows = []
    for start, stop in phases:
        span = slice(start, stop)
        est = float(np.mean(estimate[span, 2]))
        row = {"t_start": float(data.t[start]), "t_end": float(data.t[stop - 1]),
               "reference_velocity": float(np.mean(v_ref[span])), "estimate_N": est}
        for name, model in models.items():
            mean = float(np.mean(model(velocity[span])))
            row[f"{name}_N"] = mean
            row[f"{name}_error_pct"] = float(100.0 * (est - mean) / abs(mean))
        rows.append(row)
    summary = {}
    if rows:
        est = np.array([r["estimate_N"] for r in rows])
        for name in models:
            ref = np.array([r[f"{name}_N"] for r in rows])
            errors = np.array([r[f"{name}_error_pct"] for r in rows])
            summary[name] = {"overall_error_pct": _rel(est, ref),
                             "max_phase_error_pct": float(np.max(np.abs(errors)))}
    return {
        "poles": [[float(p.real), float(p.imag)] for p in np.asarray(observer.poles, complex)],
        "disturbance_bandwidth_hz": observer.disturbance_bandwidth_hz(),
        "input_delay_samples": int(obs_cfg["input_delay_samples"]),
        "phases": rows,
        "models": summary,
        "identified": identified,
        "_estimate": estimate,
    }


# ------------------------------------------------------------------------------ 3. LQG
def lqg_design(rig: RigParams, flat: dict) -> Design:
    """Our LQG design (:func:`design.design`) for the rig's two-mass mapping.

    The rigid mapping works as a design model: the coupling and current-loop modes are
    stable and discretise to poles near zero, the rigid modes are observable from the
    position. The rig has no tacho, so the design gets a tacho noise of 1000 m/s (its gain
    column is below 1e-9) and the controller is fed the observer's own prediction of it.
    The LQE's measurement covariance then spans 22 decades; scipy warns about the
    ill-conditioned (diagonal) matrix, but the position gain agrees with an encoder-only
    design to 6e-5 relative, so the warning is silenced here.
    """
    settings = {"sample_period": rig.sample_period,
                "design_delay": flat["lqg.design_delay"],
                "disturbance_bandwidth_scale": flat["lqg.disturbance_bandwidth_scale"]}
    for key, value in flat.items():
        if key.startswith(("lqg.lqr.", "lqg.lqe.")):
            settings[key[len("lqg."):]] = value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        return design(plant_params(rig), DesignSettings.from_dict(settings))


def _friction_model(rig: RigParams, flat: dict, d: Design) -> FrictionModel:
    """Friction model initialised with the identified levels (break-away = Coulomb)."""
    fm = {k[len("lqg."):]: v for k, v in flat.items() if k.startswith("lqg.friction_model.")}
    fm.setdefault("friction_model.ms_pos_init", rig.coulomb_pos)
    fm.setdefault("friction_model.ms_neg_init", -rig.coulomb_neg)
    return FrictionModel(FrictionModelParams.from_dict(fm), d.sample_period,
                         rig.encoder_resolution)


def run_lqg(rig: RigParams, data: RigData, d: Design, flat: dict, mode: str) -> dict:
    """Our controller with compensation ``mode`` tracking the recorded reference on the rig.

    Plant and observer start at the measured initial position and velocity, the observer's
    disturbance at the rig's friction there, in the representation of the mode's structure.
    """
    ts, n = data.sample_period, len(data.t)
    q0, v0 = float(data.q[0]), initial_velocity(data)
    force0 = float(data.force[0])
    sim = rig_simulator(rig, q0, v0, force=force0)
    controller = Controller(d, _friction_model(rig, flat, d), mode)
    v_ref, a_ref, jerk = reference_derivatives(data.q_ref, ts)
    structure = comp.create(mode).select(bool(v_ref[0] != 0.0 or a_ref[0] != 0.0))
    x0 = np.array([force0, q0, v0, q0, v0, float(rig.friction(v0)), 0.0])
    if structure.uses_friction_model:
        m_frs = controller.friction_model.evaluate(float(v_ref[0]), float(data.q_ref[0]) - q0)
        x0 -= m_frs * structure.offset(d.N_d, d.amp_gain)
    controller.observer.reset(x0)
    c_tacho = d.C[0]
    q_meas, u = np.empty(n), np.empty(n)
    for k in range(n):
        q = q0 if k == 0 else sim.measure().carriage_position
        tacho = float(c_tacho @ controller.observer.x)     # no tacho: zero innovation
        ref = ReferenceSample(float(data.q_ref[k]), float(v_ref[k]), float(a_ref[k]),
                              float(jerk[k]))
        result = controller.step(tacho, q, ref)
        q_meas[k], u[k] = q, result.u_servo
        sim.step(result.u_servo)
    return {"q": q_meas, "u": u, "error": data.q_ref - q_meas}


def lqg_metrics(data: RigData, run: dict) -> dict:
    """RMS and maximum tracking error (mm), the maximum after the start, peak voltage."""
    error = run["error"]
    settled = data.t >= data.t[0] + SETTLE_TIME
    finite = bool(np.all(np.isfinite(error)))
    max_settled = float(np.max(np.abs(error[settled]))) if finite else math.inf
    return {
        "rms_mm": float(1e3 * np.sqrt(np.mean(error**2))) if finite else math.inf,
        "max_mm": float(1e3 * np.max(np.abs(error))) if finite else math.inf,
        "max_settled_mm": 1e3 * max_settled,
        "u_max_V": float(np.max(np.abs(run["u"]))),
        "stable": finite and max_settled < LQG_ERROR_BOUND,
    }


def lqg_table(rig: RigParams, data: RigData, flat: dict, modes=comp.NAMES) -> dict:
    """Tracking errors of our LQG with each compensation mode on the simulated rig."""
    d = lqg_design(rig, flat)
    rows = FEEDBACK_STATES
    closed = np.linalg.eigvals(d.Phi[np.ix_(rows, rows)] - np.outer(d.Gamma[rows],
                                                                    d.feedback[rows]))
    slow = closed[np.abs(closed) > 1e-3]
    runs = {mode: run_lqg(rig, data, d, flat, mode) for mode in modes}
    return {
        "design": {
            "state_feedback_bandwidth_hz": float(np.min(np.abs(np.log(slow.astype(complex))))
                                                 / rig.sample_period / (2 * math.pi)),
            "disturbance_bandwidth_hz": d.disturbance_bandwidth_hz(),
        },
        "modes": {mode: lqg_metrics(data, run) for mode, run in runs.items()},
        "rig_controller_measured_rms_mm": float(
            1e3 * np.sqrt(np.mean((data.q_ref - data.q) ** 2))),
        "_runs": runs,
    }


# ------------------------------------------------------------------------------ output
def format_report(result: dict) -> str:
    """Human-readable summary of a replay result."""
    r = result["replay"]
    lines = [
        f"replay of {result['source']} ({result['samples']} samples, delay "
        f"{r['delay_samples']} sample(s)):",
        f"  force error     {r['force_error_pct']:8.4f} %   (benchmark "
        f"{PUBLISHED['force_error_pct']} %; undelayed controller output "
        f"{r['controller_output_error_pct']:.4f} %)",
        f"  position error  {r['position_error_pct']:8.4f} %   (benchmark "
        f"{PUBLISHED['position_error_pct']} %; raw {r['position_error_raw_pct']:.4f} %)",
        f"  velocity error  {r['velocity_error_pct']:8.4f} %   (benchmark "
        f"{PUBLISHED['velocity_error_pct']} %)",
        f"  tracking error of the rig's controller: simulated RMS "
        f"{r['tracking_rms_mm_simulated']:.4f} mm, measured {r['tracking_rms_mm_measured']:.4f}"
        " mm",
    ]
    obs = result.get("observer")
    if obs:
        lines.append(f"observer (disturbance mode {obs['disturbance_bandwidth_hz']:.1f} Hz), "
                     "constant-velocity phases, mean estimate vs model:")
        names = list(obs["models"])
        lines.append(f"  {'t (s)':>13} {'v_ref':>8} {'estimate':>9} "
                     + " ".join(f"{n + ' N':>12} {'err %':>6}" for n in names))
        for row in obs["phases"]:
            lines.append(
                f"  {row['t_start']:6.2f}-{row['t_end']:6.2f} {row['reference_velocity']:8.4f} "
                f"{row['estimate_N']:9.3f} "
                + " ".join(f"{row[n + '_N']:12.3f} {row[n + '_error_pct']:6.2f}" for n in names))
        for name, s in obs["models"].items():
            lines.append(f"  {name:<10} overall {s['overall_error_pct']:.3f} %, worst phase "
                         f"{s['max_phase_error_pct']:.3f} %")
    lqg = result.get("lqg")
    if lqg:
        des = lqg["design"]
        lines.append(f"LQG on the simulated rig (state feedback "
                     f"{des['state_feedback_bandwidth_hz']:.1f} Hz, disturbance mode "
                     f"{des['disturbance_bandwidth_hz']:.1f} Hz):")
        lines.append(f"  {'mode':<12} {'RMS mm':>9} {'max mm':>9} {'max>0.1s':>9} "
                     f"{'|u| max V':>9} stable")
        for mode, m in lqg["modes"].items():
            lines.append(f"  {mode:<12} {m['rms_mm']:9.5f} {m['max_mm']:9.5f} "
                         f"{m['max_settled_mm']:9.5f} {m['u_max_V']:9.3f} {m['stable']}")
        lines.append(f"  {'rig (meas.)':<12} {lqg['rig_controller_measured_rms_mm']:9.5f} "
                     f"{r['tracking_max_mm_measured']:9.5f}")
        lines.append(f"  {'rig (sim.)':<12} {r['tracking_rms_mm_simulated']:9.5f} "
                     f"{r['tracking_max_mm_simulated']:9.5f}")
    return "\n".join(lines)


def write_plots(folder: str | pathlib.Path, data: RigData, result: dict, sim: dict) -> list:
    """Measured vs simulated force, the position difference, observer and LQG errors (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax1.plot(data.t, data.force, label="measured", lw=0.8)
    ax1.plot(data.t, sim["force"], label="simulated", lw=0.8)
    ax1.set_ylabel("force (N)")
    ax1.legend()
    ax1.set_title(f"force error {result['replay']['force_error_pct']:.3f} %")
    ax2.plot(data.t, 1e6 * (sim["q"] - data.q), lw=0.8)
    ax2.set_ylabel("q_sim - q_meas (um)")
    ax2.set_xlabel("t (s)")
    ax2.set_title(f"position error {result['replay']['position_error_pct']:.4f} %")
    fig.tight_layout()
    written.append(folder / "rig_replay.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    obs = result.get("observer")
    if obs is not None:
        fig, ax = plt.subplots(figsize=(10, 4))
        ax.plot(data.t, obs["_estimate"][:, 2], lw=0.6, label="observer x_d")
        for name, style in (("symmetric", "k-"), ("asymmetric", "r--")):
            if name not in obs["models"]:
                continue
            for row in obs["phases"]:
                ax.plot([row["t_start"], row["t_end"]], [row[f"{name}_N"]] * 2, style, lw=2)
            ax.plot([], [], style, label=f"{name} model (identified)")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("disturbance (N)")
        ax.legend()
        fig.tight_layout()
        written.append(folder / "rig_observer.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    lqg = result.get("lqg")
    if lqg is not None:
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        ax1.plot(data.t, 1e3 * (data.q_ref - data.q), lw=0.6, label="rig controller (measured)")
        ax1.plot(data.t, 1e3 * (data.q_ref - sim["q"]), lw=0.6, label="rig controller (sim.)")
        ax1.set_ylabel("q_ref - q (mm)")
        ax1.legend(fontsize=7)
        for mode, run in lqg["_runs"].items():
            ax2.plot(data.t, 1e6 * run["error"], lw=0.6, label=f"LQG {mode}")
        ax2.set_ylim(-40, 40)
        ax2.set_xlabel("t (s)")
        ax2.set_ylabel("q_ref - q (um)")
        ax2.legend(fontsize=7, ncol=5)
        fig.tight_layout()
        written.append(folder / "rig_lqg.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return [str(p) for p in written]


def _public(tree):
    """Drop the arrays kept for plotting (keys starting with ``_``)."""
    if isinstance(tree, dict):
        return {k: _public(v) for k, v in tree.items() if not str(k).startswith("_")}
    if isinstance(tree, list):
        return [_public(v) for v in tree]
    return tree


def analyse(data: RigData, flat: dict, *, delay: int | None = None, observer: bool = True,
            lqg: bool = False) -> tuple[dict, dict]:
    """Replay (and observer, LQG) of one recording; returns the result and the replay arrays."""
    rig = RigParams.from_dict(flat)
    if abs(data.sample_period - rig.sample_period) > 1e-6 * rig.sample_period:
        raise ValueError(f"recording sampled at {data.sample_period} s, the rig at "
                         f"{rig.sample_period} s")
    sim = replay(rig, data, delay)
    result = {
        "source": data.source,
        "samples": int(len(data.t)),
        "sample_period_s": float(data.sample_period),
        "rig": dataclasses.asdict(rig),
        "plant_mapping": plant_params(rig).to_dict(),
        "published": dict(PUBLISHED),
        "replay": replay_errors(rig, data, sim),
    }
    if observer:
        result["observer"] = observer_check(rig, data, flat)
    if lqg:
        result["lqg"] = lqg_table(rig, data, flat)
    return result, sim


def build_parser() -> argparse.ArgumentParser:
    """Command line of ``emps_rig_replay``."""
    parser = argparse.ArgumentParser(
        prog="emps_rig_replay",
        description="Replay the EMPS benchmark rig in our plant simulator with its own "
        "controller; run our observer on the measured signals and our LQG on the rig.")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--data", metavar="FILE", help="benchmark record: DATA_EMPS.mat or a CSV "
                        "(t_s, q_ref_m, q_meas_m, force_N); default: the record shipped with "
                        "the package")
    source.add_argument("--bag", metavar="DIR", help="rosbag2 of our recorder (ground_truth "
                        "and reference topics)")
    parser.add_argument("--lead", type=float, default=identify.DEFAULT_LEAD,
                        help="screw lead of the bag's drive, m/rev (default %(default)s)")
    parser.add_argument("--params", metavar="FILE", action="append", default=[],
                        help="rig parameter file (emps_identify --write-params --units load); "
                        "may be repeated")
    parser.add_argument("--delay", type=int, help="samples of delay on vir (default: rig.yaml)")
    parser.add_argument("--no-observer", action="store_true", help="skip the observer check")
    parser.add_argument("--lqg", action="store_true",
                        help="also run our LQG with every compensation mode on the rig")
    parser.add_argument("--json", metavar="FILE", help="write the result as JSON")
    parser.add_argument("--plots", metavar="DIR", help="write PNG plots into DIR")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``emps_rig_replay``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        flat = load_rig_config(args.params)
        data = read_bag(args.bag, lead=args.lead) if args.bag else \
            read_record(args.data or identify.default_record())
        if args.delay is not None and args.delay < 0:
            raise ValueError("--delay must be >= 0")
        result, sim = analyse(data, flat, delay=args.delay, observer=not args.no_observer,
                              lqg=args.lqg)
        if args.plots:
            result["plots"] = write_plots(args.plots, data, result, sim)
    except (OSError, ValueError) as error:
        print(f"emps_rig_replay: error: {error}", file=sys.stderr)
        return 2
    print(format_report(result))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(_public(result), handle, indent=2)
            handle.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
