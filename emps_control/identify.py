"""Identify rigid-body and friction parameters from a recording (IDIM-LS, EMPS benchmark).

The inverse dynamic model ``force = M*ddq + friction(dq)`` is linear in its parameters, so
ordinary least squares on filtered, differentiated and decimated data estimates them. The
preprocessing follows the EMPS benchmark's own scripts (Janot, Gautier, Brunot 2019) step by
step, because the published numbers depend on it down to the filters' edge handling:

1. measured position low-passed by a 4th-order Butterworth at 100 Hz, forward and backward,
   with MATLAB's ``filtfilt`` edge padding (odd reflection of ``3*(n-1)`` samples);
2. velocity and acceleration by central differences (one-sided at both ends);
3. the first ``border - 1`` samples dropped (the benchmark's ``n_border = 50``) and, only if
   asked (``--trim-end``), the last ones: the benchmark keeps them, but one-sided differences
   there bias the fit by up to 0.6 % when a record ends in motion;
4. the regressor built at the full rate (sign of the velocity included), then every column
   and the force decimated the same way: MATLAB's ``decimate`` (8th-order Chebyshev I,
   0.05 dB, cut-off ``0.8/r`` of Nyquist, forward and backward, same sample phase);
5. ordinary least squares, ``sigma^2 = ||Y - W theta||^2 / (r - p)``,
   ``cov = sigma^2 (W^T W)^-1``.

Building the sign column before decimating matters: taking the sign of the decimated velocity
moves the Coulomb estimate by about 5 %. ``scipy.signal.decimate`` or ``resample_poly`` in
step 4, or scipy's default ``filtfilt`` padding in step 1, move the estimates by 0.05 % to
0.5 %. The force itself is not Butterworth-filtered in the benchmark's IDIM scripts
(``--filter-force`` does; it changes the estimates by less than 0.001 %).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib
import sys

import numpy as np
import scipy.io
import scipy.signal
import yaml

from .bag_reader import Series, read_series
from .cli import write_outputs
from .config import benchmark_file

DEFAULT_LEAD = 0.004
"""Screw lead of our drive (m per revolution), for the conversion of forces to screw torques."""

MODELS = {
    "symmetric": ("M", "Fv", "Fc", "offset"),
    "asymmetric": ("M", "Fv_plus", "Fc_plus", "Fv_minus", "Fc_minus"),
}
"""Parameter names of each friction model, in the order of the regressor's columns."""

UNITS = {
    "M": "kg",
    "Fv": "N s/m",
    "Fc": "N",
    "offset": "N",
    "Fv_plus": "N s/m",
    "Fc_plus": "N",
    "Fv_minus": "N s/m",
    "Fc_minus": "N",
}

GROUND_TRUTH_NAMES = ("motor", "screw", "carriage")
"""Joint names of our ``ground_truth`` topic; position of ``carriage``, effort of ``motor``."""


@dataclasses.dataclass(frozen=True)
class Recording:
    """Time (s), load-side position (m) and load-side motor force (N) of one experiment."""

    t: np.ndarray
    q: np.ndarray
    force: np.ndarray
    source: str = ""


@dataclasses.dataclass(frozen=True)
class Preprocessing:
    """Settings of the IDIM-LS preprocessing; the defaults are the EMPS benchmark's."""

    cutoff_hz: float = 100.0
    order: int = 4
    decimation: int = 10
    border: int = 50
    trim_end: int = 0
    filter_force: bool = False
    rate_hz: float | None = None


def _progress(message: str) -> None:
    """Report progress on stderr so stdout stays the result table."""
    print(f"emps_identify: {message}", file=sys.stderr, flush=True)


def read_csv(path: str | pathlib.Path) -> Recording:
    """Read a benchmark CSV (columns ``t_s``, ``q_meas_m``, ``force_N`` found by name)."""
    path = pathlib.Path(path)
    with open(path, encoding="utf-8") as handle:
        header = [name.strip() for name in handle.readline().split(",")]
    wanted = ("t_s", "q_meas_m", "force_N")
    missing = [name for name in wanted if name not in header]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
    columns = [header.index(name) for name in wanted]
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=columns, ndmin=2)
    return Recording(t=data[:, 0], q=data[:, 1], force=data[:, 2], source=str(path))


def read_mat(path: str | pathlib.Path) -> Recording:
    """Read the benchmark's ``DATA_EMPS.mat`` (``t``, ``qm``; force ``gtau * vir``)."""
    mat = scipy.io.loadmat(str(path))
    missing = [name for name in ("t", "qm", "vir", "gtau") if name not in mat]
    if missing:
        raise ValueError(f"{path}: missing variable(s) {', '.join(missing)}")
    return Recording(t=mat["t"].ravel(), q=mat["qm"].ravel(),
                     force=float(mat["gtau"].squeeze()) * mat["vir"].ravel(), source=str(path))


def read_record(path: str | pathlib.Path) -> Recording:
    """Read a benchmark record: the original ``.mat`` or a CSV with the columns above."""
    return read_mat(path) if str(path).endswith(".mat") else read_csv(path)


def default_record() -> pathlib.Path:
    """Return the EMPS benchmark record shipped with the package (``data/emps_benchmark``)."""
    return benchmark_file("DATA_EMPS.mat")


def _index(names: list[str], wanted: str, fallback: int) -> int:
    """Index of a joint by name; the documented position if the message carries no names."""
    return names.index(wanted) if wanted in names else fallback


def ground_truth_fields(msg) -> dict:
    """Carriage position and motor torque of one ``ground_truth`` message (bag reader fields)."""
    names = list(msg.name)
    return {"q": float(msg.position[_index(names, GROUND_TRUTH_NAMES[2], 2)]),
            "torque": float(msg.effort[_index(names, GROUND_TRUTH_NAMES[0], 0)])}


def series_time(series: Series) -> np.ndarray:
    """Return the header stamps (sim time), or the log times if the stamps are all equal."""
    stamps = series.stamp_s
    return stamps if np.unique(stamps).size > 1 else series.log_time_s


def recording_from_series(series: Series, lead: float, source: str) -> Recording:
    """Build the :class:`Recording` of a ``ground_truth`` series (:func:`ground_truth_fields`).

    The motor force on the load is not recorded as such: the motor torque (N m, ``effort`` of
    ``motor``) is, and ``force = torque / i`` with ``i = lead / (2 pi)``.
    """
    if not len(series):
        raise ValueError(f"{source}: topic '{series.topic}' holds no messages")
    t = series_time(series)
    order = np.argsort(t, kind="stable")
    t, q, torque = t[order], series["q"][order], series["torque"][order]
    keep = np.concatenate(([True], np.diff(t) > 0))  # a repeated stamp is a repeated message
    ratio = lead / (2.0 * math.pi)
    return Recording(t=t[keep], q=q[keep], force=torque[keep] / ratio, source=source)


def read_bag(
    path: str | pathlib.Path, lead: float = DEFAULT_LEAD, topic: str = "ground_truth"
) -> Recording:
    """Read carriage position and motor force from the ``ground_truth`` topic of our bag."""
    series = read_series(path, {topic: ground_truth_fields})[topic]
    return recording_from_series(series, lead, str(path))


def filtfilt_matlab(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Forward-backward filter padded as MATLAB's ``filtfilt`` does (the benchmark's tool)."""
    return scipy.signal.filtfilt(b, a, x, padtype="odd", padlen=3 * (max(len(a), len(b)) - 1))


def central_difference(y: np.ndarray, step: float) -> np.ndarray:
    """Differentiate by central differences, one-sided at the ends (benchmark's diffcent)."""
    dy = np.empty_like(y, dtype=float)
    dy[0] = y[1] - y[0]
    dy[-1] = y[-1] - y[-2]
    dy[1:-1] = 0.5 * (y[2:] - y[:-2])
    return dy / step


def decimate_matlab(x: np.ndarray, factor: int) -> np.ndarray:
    """Low-pass and downsample as MATLAB's ``decimate`` does, sample phase included.

    ``scipy.signal.decimate`` uses the same Chebyshev filter but pads differently and keeps
    sample 0 instead of MATLAB's ``r - (r*ceil(n/r) - n)`` (1-based).
    """
    if factor == 1:
        return np.asarray(x, dtype=float)
    b, a = scipy.signal.cheby1(8, 0.05, 0.8 / factor)
    filtered = filtfilt_matlab(b, a, np.asarray(x, dtype=float))
    count = len(x)
    first = factor - (factor * math.ceil(count / factor) - count) - 1
    return filtered[first::factor]


def sample_period(recording: Recording, rate_hz: float | None = None) -> tuple[Recording, float]:
    """Return the recording on a uniform time grid and its period.

    A recording whose steps agree to 1 % is kept as is; an irregular one (dropped or late
    messages) is interpolated, as the differences assume a constant step.
    """
    t = recording.t
    if len(t) < 3:
        raise ValueError("recording too short")
    if rate_hz:
        period = 1.0 / rate_hz
    else:  # the median step counts the steps, a gap of dropped messages does not bias it
        steps = max(round((t[-1] - t[0]) / float(np.median(np.diff(t)))), 1)
        period = (t[-1] - t[0]) / steps
    if np.max(np.abs(np.diff(t) - period)) <= 0.01 * period:
        return recording, period
    _progress("time stamps not uniform: interpolating onto a uniform grid")
    grid = t[0] + period * np.arange(int(math.floor((t[-1] - t[0]) / period)) + 1)
    uniform = Recording(
        t=grid,
        q=np.interp(grid, t, recording.q),
        force=np.interp(grid, t, recording.force),
        source=recording.source,
    )
    return uniform, period


def preprocess(
    recording: Recording, options: Preprocessing = Preprocessing()
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Velocity, acceleration and force at the full rate, edges removed, and the period."""
    recording, period = sample_period(recording, options.rate_hz)
    nyquist = 0.5 / period
    if not 0.0 < options.cutoff_hz < nyquist:
        raise ValueError(f"cut-off {options.cutoff_hz} Hz must lie in (0, {nyquist:g}) Hz")
    b, a = scipy.signal.butter(options.order, options.cutoff_hz / nyquist)
    q_f = filtfilt_matlab(b, a, recording.q)
    dq = central_difference(q_f, period)
    ddq = central_difference(dq, period)
    force = filtfilt_matlab(b, a, recording.force) if options.filter_force else recording.force
    keep = slice(max(options.border - 1, 0), len(dq) - max(options.trim_end, 0))
    return dq[keep], ddq[keep], np.asarray(force[keep], dtype=float), period


def regressor(model: str, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """Observation matrix of a friction model, one column per parameter of ``MODELS``.

    Asymmetric columns use ``(1 +- sign(dq)) / 2`` like the benchmark, so ``Fc_minus`` is
    the magnitude of the Coulomb force in negative motion.
    """
    sign = np.sign(dq)
    if model == "symmetric":
        return np.column_stack([ddq, dq, sign, np.ones_like(dq)])
    if model == "asymmetric":
        plus, minus = 0.5 * (1.0 + sign), 0.5 * (1.0 - sign)
        return np.column_stack([ddq, dq * plus, sign * plus, dq * minus, sign * minus])
    raise ValueError(f"unknown model '{model}' (known: {', '.join(MODELS)})")


def least_squares(w: np.ndarray, y: np.ndarray, names: tuple[str, ...]) -> dict:
    """Ordinary least squares with the standard deviations and fit statistics of IDIM-LS."""
    rows, count = w.shape
    if rows <= count:
        raise ValueError(f"{rows} decimated samples for {count} parameters: recording too short")
    theta, *_ = np.linalg.lstsq(w, y, rcond=None)
    residual = y - w @ theta
    sigma2 = float(residual @ residual) / (rows - count)
    std = np.sqrt(sigma2 * np.diag(np.linalg.inv(w.T @ w)))
    return {
        "parameters": {
            name: {
                "value": float(value),
                "std": float(dev),
                "std_pct": float(100.0 * dev / abs(value)) if value else math.inf,
                "unit": UNITS[name],
            }
            for name, value, dev in zip(names, theta, std, strict=True)
        },
        "relative_error_pct": float(100.0 * np.linalg.norm(residual) / np.linalg.norm(y)),
        "condition_number": float(np.linalg.cond(w)),
        "sigma": math.sqrt(sigma2),
        "rows": int(rows),
    }


def identify(recording: Recording, options: Preprocessing = Preprocessing()) -> dict:
    """Estimate both friction models from one recording; the result is JSON-serialisable."""
    _progress(f"preprocessing {len(recording.t)} samples")
    dq, ddq, force, period = preprocess(recording, options)
    y = decimate_matlab(force, options.decimation)
    models = {}
    for model, names in MODELS.items():
        _progress(f"fitting the {model} model")
        w_full = regressor(model, dq, ddq)
        w = np.column_stack(
            [decimate_matlab(w_full[:, k], options.decimation) for k in range(w_full.shape[1])]
        )
        models[model] = least_squares(w, y, names)
    return {
        "source": recording.source,
        "samples": int(len(recording.t)),
        "sample_period_s": float(period),
        "preprocessing": {
            "butterworth_order": options.order,
            "cutoff_hz": options.cutoff_hz,
            "zero_phase": True,
            "differentiation": "central",
            "border": options.border,
            "trim_end": options.trim_end,
            "decimation": options.decimation,
            "decimation_filter": "chebyshev1 order 8, 0.05 dB, 0.8/r, forward-backward",
            "filter_force": options.filter_force,
        },
        "models": models,
    }


def format_table(result: dict) -> str:
    """Human-readable table of the estimates of every model."""
    lines = [
        f"{'model':<11} {'parameter':<9} {'estimate':>12} {'std':>10} {'std %':>7}  unit",
    ]
    for model, fit in result["models"].items():
        for name, par in fit["parameters"].items():
            lines.append(
                f"{model:<11} {name:<9} {par['value']:12.4f} {par['std']:10.4f} "
                f"{par['std_pct']:7.2f}  {par['unit']}"
            )
        lines.append(
            f"{model:<11} relative error {fit['relative_error_pct']:.4f} %, "
            f"condition number {fit['condition_number']:.4f}, {fit['rows']} rows"
        )
    return "\n".join(lines)


def _friction_of(result: dict, model: str) -> dict:
    """Coulomb magnitudes per direction, viscous coefficient, offset and mass (load side)."""
    par = {k: v["value"] for k, v in result["models"][model]["parameters"].items()}
    if model == "symmetric":
        return {
            "mass": par["M"],
            "viscous": par["Fv"],
            "coulomb_pos": par["Fc"],
            "coulomb_neg": par["Fc"],
            "offset": par["offset"],
        }
    return {
        "mass": par["M"],
        "viscous": 0.5 * (par["Fv_plus"] + par["Fv_minus"]),
        "coulomb_pos": par["Fc_plus"],
        "coulomb_neg": par["Fc_minus"],
        "offset": 0.0,
    }


def parameter_document(
    result: dict,
    *,
    lead: float = DEFAULT_LEAD,
    units: str = "screw",
    model: str | None = None,
    breakaway_ratio: float = 1.0,
) -> tuple[dict, str]:
    """ROS 2 parameter document (``controller:`` and ``plant_sim:``) and the model used.

    ``units='screw'`` converts to screw torques: ``torque = force * i``, ``viscous = Fv * i^2``
    with ``i = lead / (2 pi)``; the plant's single viscous coefficient is the mean of both
    directions for the asymmetric model. ``units='load'`` keeps kg, N and N s/m, for a rig
    parameter set (``rig.*``). The data give Coulomb levels only; break-away torques are
    ``breakaway_ratio`` times them. The default model is the asymmetric one for the screw
    (per-direction levels) and the symmetric one, the benchmark's reference, for the rig.
    """
    if units not in ("screw", "load"):
        raise ValueError(f"unknown units '{units}' (screw or load)")
    if breakaway_ratio < 1.0:
        raise ValueError("break-away must not be below the Coulomb level (ratio >= 1)")
    model = model or ("asymmetric" if units == "screw" else "symmetric")
    fr = _friction_of(result, model)
    if units == "screw":
        ratio = lead / (2.0 * math.pi)
        pos, neg = fr["coulomb_pos"] * ratio, fr["coulomb_neg"] * ratio
        plant = {
            "friction": {
                "coulomb_pos": pos,
                "coulomb_neg": neg,
                "viscous": fr["viscous"] * ratio**2,
                "breakaway_pos": breakaway_ratio * pos,
                "breakaway_neg": breakaway_ratio * neg,
            }
        }
    else:
        pos, neg = fr["coulomb_pos"], fr["coulomb_neg"]
        plant = {
            "rig": {k: fr[k] for k in ("mass", "viscous", "coulomb_pos", "coulomb_neg", "offset")}
        }
    controller = {
        "friction_model": {
            "ms_pos_init": breakaway_ratio * pos,
            "ms_neg_init": -breakaway_ratio * neg,
        }
    }
    document = {
        "/**/controller": {"ros__parameters": _floats(controller)},
        "/**/plant_sim": {"ros__parameters": _floats(plant)},
    }
    return document, model


def _floats(tree: dict) -> dict:
    """Plain Python floats, so the YAML holds no numpy tags."""
    return {k: _floats(v) if isinstance(v, dict) else float(v) for k, v in tree.items()}


def write_params(
    path: str | pathlib.Path,
    result: dict,
    *,
    lead: float = DEFAULT_LEAD,
    units: str = "screw",
    model: str | None = None,
    breakaway_ratio: float = 1.0,
) -> None:
    """Write the identified friction as a ROS 2 parameter file with a provenance header."""
    document, model = parameter_document(
        result, lead=lead, units=units, model=model, breakaway_ratio=breakaway_ratio
    )
    unit_note = (
        f"screw torques N m (lead {lead} m/rev), viscous N m s/rad"
        if units == "screw"
        else "load side: kg, N, N s/m; controller break-away in N"
    )
    header = (
        "# Identified by emps_identify (IDIM-LS) from "
        f"{result.get('source') or 'a recording'}\n"
        f"# model: {model}; units: {unit_note}; break-away = {breakaway_ratio} x Coulomb\n"
    )
    with open(path, "w", encoding="utf-8") as handle:
        handle.write(header)
        yaml.safe_dump(document, handle, sort_keys=False, default_flow_style=False)


def build_parser() -> argparse.ArgumentParser:
    """Command line of ``emps_identify``."""
    parser = argparse.ArgumentParser(
        prog="emps_identify",
        description="Identify mass and friction (IDIM-LS, EMPS benchmark preprocessing).",
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--data", metavar="FILE",
                        help="benchmark record: DATA_EMPS.mat or a CSV (t_s, q_meas_m, force_N); "
                        "default: the record shipped with the package")
    source.add_argument("--bag", metavar="DIR", help="rosbag2 recorded by our recorder")
    parser.add_argument("--topic", default="ground_truth", help="bag topic (default %(default)s)")
    parser.add_argument("--json", metavar="FILE", help="write the result as JSON")
    parser.add_argument("--write-params", metavar="FILE", help="write a ROS 2 parameter YAML")
    parser.add_argument(
        "--lead", type=float, default=DEFAULT_LEAD, help="screw lead, m/rev (default %(default)s)"
    )
    parser.add_argument(
        "--units",
        choices=("screw", "load"),
        default="screw",
        help="parameter file in screw torques (default) or load-side forces (rig.*)",
    )
    parser.add_argument(
        "--param-model",
        choices=tuple(MODELS),
        help="model for the parameter file (default: asymmetric for screw, symmetric for load)",
    )
    parser.add_argument(
        "--breakaway-ratio", type=float, default=1.0, help="break-away / Coulomb (default 1)"
    )
    defaults = Preprocessing()
    parser.add_argument("--cutoff-hz", type=float, default=defaults.cutoff_hz)
    parser.add_argument("--order", type=int, default=defaults.order)
    parser.add_argument("--decimation", type=int, default=defaults.decimation)
    parser.add_argument(
        "--border", type=int, default=defaults.border, help="first sample kept (1-based)"
    )
    parser.add_argument(
        "--trim-end",
        type=int,
        default=defaults.trim_end,
        help="samples dropped at the end (benchmark: 0; the one-sided differences there bias "
        "the fit by up to 0.6 %% if the record ends in motion)",
    )
    parser.add_argument(
        "--filter-force", action="store_true", help="Butterworth-filter the force too"
    )
    parser.add_argument("--rate-hz", type=float, help="sample rate (default: from the stamps)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``emps_identify``; returns the exit status."""
    args = build_parser().parse_args(argv)
    options = Preprocessing(
        cutoff_hz=args.cutoff_hz,
        order=args.order,
        decimation=args.decimation,
        border=args.border,
        trim_end=args.trim_end,
        filter_force=args.filter_force,
        rate_hz=args.rate_hz,
    )
    try:
        if not args.bag:
            data = args.data or default_record()
            _progress(f"reading {data}")
            recording = read_record(data)
        else:
            _progress(f"reading bag {args.bag}")
            recording = read_bag(args.bag, lead=args.lead, topic=args.topic)
        result = identify(recording, options)
        if args.write_params:
            write_params(
                args.write_params,
                result,
                lead=args.lead,
                units=args.units,
                model=args.param_model,
                breakaway_ratio=args.breakaway_ratio,
            )
    except (OSError, ValueError) as error:
        print(f"emps_identify: error: {error}", file=sys.stderr)
        return 2
    print(format_table(result))
    return write_outputs("emps_identify", args.json, result)


if __name__ == "__main__":
    sys.exit(main())
