"""The plant's derived figures, as the paper's section 2 quotes them (``emps_plant_report``).

The resonance frequency of the linear model, the motor torque range, the largest friction
torque (break-away, or sliding at the reference profile's peak velocity) and its share of the
motor torque (the paper: about 30 %), the torque that holds 150 N on the carriage, the encoder
resolution and the sample period, as a table (:func:`format_table`) or a dict; the plots of
the friction characteristic (paper fig. 2) and the Bode plot of the mechanics. The command
line that loads the parameter files is :mod:`emps_control.plant_report`.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from .friction import Friction
from .model import linear_model
from .params import PlantParams

HOLD_FORCE = 150.0  # N, the load force of the paper's disturbance test

# Key -> (table label, unit, scale from the SI value to the printed one, format).
FIGURES = {
    "resonance_hz": ("resonance frequency (linear model)", "Hz", 1.0, "{:.2f}"),
    "max_motor_torque_nm": ("max motor torque", "N m", 1.0, "{:.4f}"),
    "max_friction_torque_nm": ("max friction torque", "N m", 1.0, "{:.4f}"),
    "friction_share": ("max friction / max motor torque", "%", 100.0, "{:.1f}"),
    "hold_150n_torque_nm": ("torque holding 150 N on the carriage", "N m", 1.0, "{:.4f}"),
    "encoder_resolution_um": ("encoder resolution", "um", 1.0, "{:.3f}"),
    "sample_period_s": ("sample period", "s", 1.0, "{:g}"),
}


def plant_figures(params: PlantParams, peak_velocity: float) -> dict:
    """Return the derived figures of the plant (SI, plain floats, the keys of ``FIGURES``).

    ``peak_velocity`` is the reference profile's peak carriage velocity (m/s); friction is
    evaluated up to the matching screw speed ``peak_velocity / i``.
    """
    if not (math.isfinite(peak_velocity) and peak_velocity >= 0.0):
        raise ValueError(f"peak_velocity must be finite and >= 0, got {peak_velocity!r}")
    friction = Friction.from_params(params)
    max_friction = friction.max_torque(peak_velocity / params.gear_ratio)
    return {
        "resonance_hz": float(linear_model(params).resonance_hz()),
        "max_motor_torque_nm": float(params.max_motor_torque),
        "max_friction_torque_nm": float(max_friction),
        "friction_share": float(max_friction / params.max_motor_torque),
        "hold_150n_torque_nm": float(HOLD_FORCE * params.gear_ratio),
        "encoder_resolution_um": float(params.encoder_resolution * 1e6),
        "sample_period_s": float(params.sample_period),
    }


def format_table(figures: dict, peak_velocity: float) -> str:
    """Render the figures as an aligned text table."""
    rows = []
    for key, (label, unit, scale, fmt) in FIGURES.items():
        if key == "max_friction_torque_nm":
            label = f"{label} (|v| <= {peak_velocity:g} m/s)"
        rows.append((label, fmt.format(figures[key] * scale), unit))
    width = max(len(r[0]) for r in rows)
    value_width = max(len(r[1]) for r in rows)
    lines = [f"{'EMPS plant':<{width}}  {'value':>{value_width}}  unit"]
    lines += [f"{label:<{width}}  {value:>{value_width}}  {unit}" for label, value, unit in rows]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- plots
def _friction_curve(friction: Friction, v_max: float, gear: float):
    """Sliding friction per direction: carriage velocities (m/s) and torques (N m)."""
    if friction.stribeck_velocity > 0:
        # Resolve the Stribeck dip: dense near zero, where the curve starts at break-away.
        low = min(friction.stribeck_velocity * gear * 1e-3, v_max * 1e-6)
        v = np.unique(np.concatenate([np.geomspace(low, v_max, 400),
                                      np.linspace(0.0, v_max, 200)[1:]]))
    else:
        v = np.linspace(0.0, v_max, 200)[1:]
    v = np.concatenate([[0.0], v])
    torque_pos = np.array([friction.sliding(x / gear, 1) for x in v])
    torque_neg = np.array([friction.sliding(-x / gear, -1) for x in v])
    return v, torque_pos, -v, torque_neg


def _wheel(engaged: bool) -> str:
    return "friction wheel " + ("engaged" if engaged else "disengaged")


def plot_friction(params: PlantParams, peak_velocity: float, path) -> None:
    """Friction torque against carriage velocity (paper fig. 2), break-away torques at v = 0."""
    import matplotlib.pyplot as plt

    gear = params.gear_ratio
    v_max = 1.2 * peak_velocity if peak_velocity > 0 else 0.06
    friction = Friction.from_params(params)
    other = Friction.from_params(params.replace(**{
        "friction_wheel.engaged": not params.wheel_engaged}))
    fig, ax = plt.subplots(figsize=(7.5, 5.0), layout="constrained")
    extent = 0.0
    for fr, style, label in (
            (friction, dict(color="C0", lw=2.0), "configured: " + _wheel(params.wheel_engaged)),
            (other, dict(color="0.6", lw=1.0, ls="--"), _wheel(not params.wheel_engaged))):
        vp, tp, vn, tn = _friction_curve(fr, v_max, gear)
        ax.plot(vp, tp, **style, label=f"sliding, {label}")
        ax.plot(vn, tn, **style)
        ax.plot([0.0, 0.0], [fr.breakaway_neg, fr.breakaway_pos], **style)
        extent = max(extent, np.max(np.abs(tp)), np.max(np.abs(tn)), fr.max_torque(v_max / gear))
    ax.plot([0.0, 0.0], [friction.breakaway_neg, friction.breakaway_pos], "o", color="C3",
            ms=7, zorder=5, label="break-away torques $M_{S+}$, $M_{S-}$")
    ax.annotate(f"$M_{{S+}}$ = {friction.breakaway_pos * 1e3:.1f} mN m",
                (0.0, friction.breakaway_pos), xytext=(-8, 6), textcoords="offset points",
                ha="right", va="bottom")
    ax.annotate(f"$M_{{S-}}$ = {friction.breakaway_neg * 1e3:.1f} mN m",
                (0.0, friction.breakaway_neg), xytext=(8, -6), textcoords="offset points",
                ha="left", va="top")
    if peak_velocity > 0:
        for sign in (1, -1):
            ax.axvline(sign * peak_velocity, color="0.3", lw=0.8, ls=":")
            ax.text(sign * peak_velocity, 0.98, "reference peak velocity", fontsize=8,
                    rotation=90, ha="right", va="top", color="0.3",
                    transform=ax.get_xaxis_transform())
    ax.axhline(0.0, color="k", lw=0.6)
    figures = plant_figures(params, peak_velocity)
    stribeck = (f", Stribeck velocity {params.stribeck_velocity:g} rad/s"
                if params.stribeck_velocity > 0 else "")
    ax.set_title("Load-side friction of the EMPS ball screw (Coulomb + viscous"
                 f"{stribeck})\nmax |friction| = {figures['max_friction_torque_nm']:.4f} N m"
                 f" = {figures['friction_share']:.0%} of the motor torque "
                 f"{figures['max_motor_torque_nm']:.4f} N m", fontsize=10)
    ax.set_xlabel("carriage velocity $v$ (m/s)")
    ax.set_ylabel("friction torque $M_{fr}$ on the screw (N m)")
    ax.set_xlim(-v_max, v_max)
    ax.set_ylim(-1.3 * extent, 1.3 * extent)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center left", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def mechanics_response(params: PlantParams, freq_hz: np.ndarray):
    """Frequency responses from motor torque (the ``M_m`` state) to motor and carriage velocity.

    Return ``(motor, carriage)`` complex arrays in (rad/s)/(N m) and (m/s)/(N m), from the
    linear model (A1) without the current loop: states ``[phi_m, omega_m, phi_l, omega_l]``
    driven by ``M_m`` through the ``A_p`` column of ``M_m``.
    """
    import control

    a_p = linear_model(params).A_p
    c = np.zeros((2, 4))
    c[0, 1] = 1.0                  # omega_m
    c[1, 3] = params.gear_ratio    # carriage velocity i * omega_l
    system = control.ss(a_p[1:, 1:], a_p[1:, :1], c, np.zeros((2, 1)))
    response = control.frequency_response(system, 2 * np.pi * np.asarray(freq_hz),
                                          squeeze=False)
    values = np.asarray(response.complex)
    return values[0, 0], values[1, 0]


def plot_frequency_response(params: PlantParams, path) -> None:
    """Bode plot from motor torque to motor and carriage velocity, resonance marked."""
    import matplotlib.pyplot as plt

    resonance = linear_model(params).resonance_hz()
    freq = np.unique(np.concatenate([np.geomspace(1.0, 1000.0, 2000), [resonance]]))
    motor, carriage = mechanics_response(params, freq)
    fig, (ax_mag, ax_ph) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True,
                                        layout="constrained")
    for values, color, label in (
            (motor, "C0", r"motor velocity $\omega_m$ / $M_m$ [(rad/s)/(N m)]"),
            (carriage, "C1", r"carriage velocity $v$ / $M_m$ [(m/s)/(N m)]")):
        ax_mag.semilogx(freq, 20 * np.log10(np.abs(values)), color=color, label=label)
        ax_ph.semilogx(freq, np.degrees(np.unwrap(np.angle(values))), color=color, label=label)
    for ax in (ax_mag, ax_ph):
        ax.axvline(resonance, color="C3", lw=1.0, ls="--")
        ax.grid(True, which="both", alpha=0.3)
    ax_mag.annotate(f"resonance {resonance:.1f} Hz", (resonance, 1.0),
                    xycoords=("data", "axes fraction"), xytext=(6, -14),
                    textcoords="offset points", color="C3")
    ax_mag.set_ylabel("magnitude (dB)")
    ax_mag.legend(loc="lower left", fontsize=8)
    ax_mag.set_title("EMPS mechanics, linear model (A1): from motor torque $M_m$", fontsize=10)
    ax_ph.set_ylabel("phase (deg)")
    ax_ph.set_xlabel("frequency (Hz)")
    ax_ph.set_yticks(np.arange(-270, 181, 90))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_plots(params: PlantParams, peak_velocity: float, folder) -> list[pathlib.Path]:
    """Write ``friction_characteristic.png`` and ``frequency_response.png``; return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    friction_path = folder / "friction_characteristic.png"
    bode_path = folder / "frequency_response.png"
    plot_friction(params, peak_velocity, friction_path)
    plot_frequency_response(params, bode_path)
    return [friction_path, bode_path]
