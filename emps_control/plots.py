"""Figures of the paper from evaluation traces (matplotlib, written as PNG)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

# Which paper figures each of our plots corresponds to.
PAPER_FIGURES = {
    ("unidirectional", "none"): "7 (top)", ("reversal", "none"): "7 (bottom)",
    ("disturbance", "none"): "8", ("disturbance", "linear"): "11",
    ("disturbance", "injected"): "15", ("disturbance", "feedforward"): "21",
    ("reversal", "linear"): "10, 12", ("reversal", "injected"): "14, 16 (17, 18 at scale 0.5)",
    ("reversal", "feedforward"): "20, 22",
}


def _scale_tag(scale: float) -> str:
    return f"{scale:g}".replace(".", "p")


def _finish(fig, ax, ylabel: str, title: str, path: str, xlabel: str = "time (s)") -> str:
    """Label, save and close one figure (a time history by default); returns its path."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_evaluation_plots(traces: dict, folder: str) -> list[str]:
    """Position errors per scenario and scale (modes overlaid) and friction estimates."""
    os.makedirs(folder, exist_ok=True)
    written = []
    groups = {}
    for (scenario, mode, scale), trace in traces.items():
        groups.setdefault((scenario, scale), []).append((mode, trace))
    for (scenario, scale), items in groups.items():
        fig, ax = plt.subplots(figsize=(8, 4))
        for mode, (profile, data) in items:
            ax.plot(data["time"], data["error"] * 1e6, label=mode, linewidth=1)
        ax.axhspan(-1.25, 1.25, color="0.85", label="+-1 count")
        for name, t in profile.events.items():
            if name in ("start", "reversal", "end"):
                ax.axvline(t, color="0.5", linestyle=":", linewidth=0.8)
        written.append(_finish(
            fig, ax, "position error (um)",
            f"{scenario}: position error, disturbance bandwidth scale {scale:g}",
            os.path.join(folder, f"error_{scenario}_scale{_scale_tag(scale)}.png")))
    for (scenario, mode, scale), (profile, data) in traces.items():
        if scenario != "reversal" or mode == "none":
            continue
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(data["time"], data["friction_torque"] * 1e3, color="0.6", label="plant friction")
        ax.plot(data["time"], data["x_ed"] * 1e3, label="x_ed", linewidth=1)
        if mode != "linear":
            ax.plot(data["time"], data["m_frs"] * 1e3, label="M_frs", linewidth=1)
            ax.plot(data["time"], (data["x_ed"] + data["m_frs"]) * 1e3, label="x_ed + M_frs",
                    linewidth=1.2)
        written.append(_finish(
            fig, ax, "friction torque (mN m)",
            f"reversal: friction estimate, {mode}, scale {scale:g}",
            os.path.join(folder, f"friction_estimate_{mode}_scale{_scale_tag(scale)}.png")))
    return written


def write_loop_plots(d, plant, folder: str) -> list[str]:
    """Bode of the loop at the plant input, |S| and |T|, Nyquist; both observer structures.

    ``d`` is the design, ``plant`` the plant ``u -> y`` (``design_report.analyse``).
    """
    import control
    import numpy as np

    from . import margins as mg

    os.makedirs(folder, exist_ok=True)
    omega = mg.frequency_grid(d.sample_period)
    hz = omega / (2 * np.pi)
    loops = {name: control.frequency_response(
        mg.loop_at_input(d, name == mg.STRUCTURES[0], plant), omega).complex
        for name in mg.STRUCTURES}
    written = []
    fig, (ax_mag, ax_phase) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, resp in loops.items():
        ax_mag.semilogx(hz, 20 * np.log10(np.abs(resp)), label=name)
        phase = np.degrees(np.unwrap(np.angle(resp)))
        phase -= 360.0 * np.ceil(phase[0] / 360.0)      # low-frequency phase in (-360, 0]
        ax_phase.semilogx(hz, phase, label=name)
    ax_mag.axhline(0, color="0.5", linewidth=0.8)
    ax_mag.set_ylabel("|L| (dB)")
    ax_phase.set_ylabel("phase of L (deg)")
    ax_phase.set_xlabel("frequency (Hz)")
    for ax in (ax_mag, ax_phase):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    ax_mag.set_title("loop at the plant input, L = -K P")
    fig.tight_layout()
    written.append(os.path.join(folder, "loop_bode.png"))
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    for name, resp in loops.items():
        ax.semilogx(hz, 20 * np.log10(np.abs(1 / (1 + resp))), label=f"|S|, {name}")
        ax.semilogx(hz, 20 * np.log10(np.abs(resp / (1 + resp))), "--", label=f"|T|, {name}")
    ax.axhline(20 * np.log10(2.0), color="0.5", linestyle=":", label="Ms = 2 (6 dB)")
    written.append(_finish(fig, ax, "magnitude (dB)", "sensitivity and complementary "
                           "sensitivity at the plant input",
                           os.path.join(folder, "loop_sensitivity.png"), "frequency (Hz)"))
    fig, ax = plt.subplots(figsize=(6, 6))
    for name, resp in loops.items():
        ax.plot(resp.real, resp.imag, label=name, linewidth=1)
        ax.plot(resp.real, -resp.imag, color="0.7", linewidth=0.5)
    circle = np.exp(1j * np.linspace(0, 2 * np.pi, 200))
    ax.plot(-1 + 0.5 * circle.real, 0.5 * circle.imag, ":", color="0.4", label="|1 + L| = 0.5")
    ax.plot([-1], [0], "r+", markersize=12)
    ax.set_xlim(-3, 1)
    ax.set_ylim(-2, 2)
    ax.set_aspect("equal")
    written.append(_finish(fig, ax, "Im L", "Nyquist (zoomed on -1)",
                           os.path.join(folder, "loop_nyquist.png"), "Re L"))
    return written
