"""The rig checks' text report and plots."""

from __future__ import annotations

import pathlib

from .rig_data import RigData

PUBLISHED = {"force_error_pct": 5.848, "position_error_pct": 0.013752,
             "velocity_error_pct": 0.22911}
"""The benchmark's own closed-loop simulation errors on DATA_EMPS (params.json)."""

MEASURED_TRACKING_RMS_MM = 0.578
"""RMS of ``q_ref - q_meas`` of the rig's own controller on DATA_EMPS (README)."""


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


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    """Lay out, write and close one figure (closed, so a long replay session keeps no figures)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    written.append(_save(fig, folder / "rig_replay.png"))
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
        written.append(_save(fig, folder / "rig_observer.png"))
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
        written.append(_save(fig, folder / "rig_lqg.png"))
    return [str(p) for p in written]
