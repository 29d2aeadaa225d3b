"""``emps_design_report``: the LQG design and its robustness, as numbers, JSON and plots.

Poles of the state feedback and of both observers, the disturbance mode, the gains, and per
observer structure the margins of the loop broken at the plant input (:mod:`.margins`) on the
simulated plant with its own command delay: delay, gain (both ways) and phase margins, the
sensitivity peak, the loop with one more sample of delay, and the loop while the screw sticks.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from . import margins as mg
from .cli import write_outputs
from .design import DISTURBANCE, FEEDBACK_STATES, Design, DesignError, DesignSettings, design
from .scenario import Setup


def _poles(z: np.ndarray, sample_period: float) -> list[dict]:
    """Discrete poles with their equivalent continuous frequency and damping, slowest first."""
    rows = []
    for p in sorted(np.asarray(z, dtype=complex), key=lambda p: -abs(p)):
        s = complex(np.log(p)) / sample_period if abs(p) > 1e-12 else complex(-math.inf)
        wn = abs(s)
        rows.append({"z": [p.real, p.imag], "abs": abs(p),
                     "hz": wn / (2 * math.pi) if math.isfinite(wn) else None,
                     "damping": -s.real / wn if math.isfinite(wn) and wn > 0 else None})
    return rows


def observer_poles(d: Design, augmented: bool) -> np.ndarray:
    """Error dynamics ``Phi (I - M C)`` of the current estimator, previous command aside."""
    n = DISTURBANCE + 1 if augmented else DISTURBANCE
    gain = (d.M_aug if augmented else d.M_plain)[:n]
    phi, c = d.Phi[:n, :n], d.C[:, :n]
    return np.linalg.eigvals(phi @ (np.eye(n) - gain @ c))


def analyse(setup: Setup):
    """Return the design, the plant's delay at its sample period and the plant ``u -> y``.

    The plant keeps its delay in samples at the controller's period, as ``scenario.run`` does.
    """
    d = design(setup.model, DesignSettings.from_dict(setup.controller))
    ts = d.sample_period
    delay = setup.plant.command_delay * ts / setup.plant.sample_period
    return d, delay, mg.plant_system(setup.plant, ts, delay)


def report(setup: Setup, analysis=None) -> dict:
    """Everything the report prints, as a JSON-ready dict (``analysis``: from :func:`analyse`)."""
    d, delay, nominal = analysis or analyse(setup)
    plant, ts = setup.plant, d.sample_period
    closed = (d.Phi[np.ix_(FEEDBACK_STATES, FEEDBACK_STATES)]
              - np.outer(d.Gamma[FEEDBACK_STATES], d.feedback[FEEDBACK_STATES]))
    structures = {}
    for name in mg.STRUCTURES:
        augmented = name == mg.STRUCTURES[0]
        figures = mg.margins(mg.loop_at_input(d, augmented, nominal))
        later = mg.margins(mg.loop_at_input(d, augmented, mg.extra_delay(nominal, 1)))
        structures[name] = {
            **figures.as_dict(),
            "goals_missed": mg.goals_missed(figures),
            "one_more_sample_spectral_radius": later.spectral_radius,
            "sticking_spectral_radius": mg.sticking_spectral_radius(d, augmented, plant, delay),
            "one_more_sample_sticking_mode": dict(zip(("abs", "hz"), mg.sticking_mode(
                d, augmented, plant, delay, extra_samples=1))),
            "observer_poles": _poles(observer_poles(d, augmented), ts),
        }
    return {
        "sample_period_s": ts, "design_delay_s": d.design_delay, "plant_delay_s": delay,
        "disturbance_bandwidth_scale": float(setup.controller["disturbance_bandwidth_scale"]),
        "gains": {"K_p": d.K_p.tolist(), "K_u": d.K_u, "K_r": d.K_r.tolist(), "K_d": d.K_d,
                  "K_d_times_K_amp": d.K_d * d.amp_gain},
        "state_feedback_poles": _poles(np.linalg.eigvals(closed), ts),
        "disturbance_mode": {"z": d.disturbance_pole.real,
                             "bandwidth_hz": d.disturbance_bandwidth_hz()},
        "goals": {k: f"{sense} {limit:g}" for k, (sense, limit) in mg.GOALS.items()},
        "structures": structures,
    }


def _pole_text(rows: list[dict]) -> str:
    return ", ".join(f"|z| {r['abs']:.4f} ({r['hz']:.1f} Hz, zeta {r['damping']:.2f})"
                     if r["hz"] is not None else f"|z| {r['abs']:.1e}" for r in rows)


def format_report(result: dict) -> str:
    """Human-readable summary."""
    g = result["gains"]
    lines = [
        f"sample period {result['sample_period_s'] * 1e3:g} ms, design delay "
        f"{result['design_delay_s'] * 1e3:g} ms, plant delay {result['plant_delay_s'] * 1e3:g} ms",
        "K_p (M_m, phi_m, omega_m, phi_l, omega_l): "
        + ", ".join(f"{k:.4g}" for k in g["K_p"]) + f"; K_u {g['K_u']:.4g}",
        "K_r (x, v, a, jerk): " + ", ".join(f"{k:.4g}" for k in g["K_r"]),
        f"K_d {g['K_d']:.4g} V/(N m), K_d*K_amp {g['K_d_times_K_amp']:.3f}",
        f"disturbance mode: z = {result['disturbance_mode']['z']:.4f}, "
        f"{result['disturbance_mode']['bandwidth_hz']:.1f} Hz",
        "state feedback poles: " + _pole_text(result["state_feedback_poles"]),
        "",
        f"{'structure':<27}{'delay margin':>13}{'GM low':>9}{'GM high':>9}{'PM':>8}{'Ms':>7}"
        f"{'+1 sample':>11}{'sticking':>10}{'sticking +1':>18}  goals",
    ]
    for name, s in result["structures"].items():
        missed = ", ".join(s["goals_missed"]) or "met"
        late_stick = s["one_more_sample_sticking_mode"]
        lines.append(
            f"{name:<27}{s['delay_margin_samples']:>10.2f} Ts{s['gain_margin_low_db']:>7.1f}dB"
            f"{s['gain_margin_high_db']:>7.1f}dB{s['phase_margin_deg']:>7.1f}°"
            f"{s['sensitivity_peak']:>7.2f}{s['one_more_sample_spectral_radius']:>11.4f}"
            f"{s['sticking_spectral_radius']:>10.4f}"
            f"{late_stick['abs']:>9.4f} @{late_stick['hz']:>4.0f} Hz"
            f"  {missed}")
    for name, s in result["structures"].items():
        lines.append(f"observer poles, {name}: " + _pole_text(s["observer_poles"]))
    lines.append("goals: " + ", ".join(f"{k} {v}" for k, v in result["goals"].items())
                 + "; '+1 sample' and 'sticking' are closed-loop spectral radii (< 1 stable); "
                 "'sticking +1': the least damped stuck-screw mode with one more sample of "
                 "delay, the integrator aside (> 1: a stick-slip limit cycle at rest)")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="emps_design_report",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--params", action="append", default=[],
                        help="ROS 2 parameter file overriding config/ (repeatable)")
    parser.add_argument("--plant-params", action="append", default=[],
                        help="parameter file changing the simulated plant only (repeatable)")
    parser.add_argument("--json", help="write the report as JSON to this file")
    parser.add_argument("--plots", help="write Bode, |S| and |T|, Nyquist PNGs to this folder")
    args = parser.parse_args(argv)
    try:
        setup = Setup.load(args.params, args.plant_params)
        analysis = analyse(setup)
        result = report(setup, analysis)
    except (ValueError, OSError, DesignError) as err:
        print(f"emps_design_report: {err}", file=sys.stderr)
        return 2
    print(format_report(result))

    def plots():
        from .plots import write_loop_plots
        return write_loop_plots(analysis[0], analysis[2], args.plots)
    return write_outputs("emps_design_report", args.json, result, args.plots and plots)


if __name__ == "__main__":
    sys.exit(main())
