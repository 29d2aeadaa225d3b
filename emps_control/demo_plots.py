"""The adaptation run's figure of ``emps_demo`` (the scenario runs use :mod:`plots`)."""

from __future__ import annotations

import pathlib


def write_adaptation_plot(series: dict, result: dict, plots: pathlib.Path) -> str:
    """Plot M_S+ / M_S- of the adaptation run (its ``controller_state_series``) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    on = series["time"][series["adapt"] == 1.0]
    for ax, key, label in ((axes[0], "ms_pos", "M_S+"), (axes[1], "ms_neg", "M_S-")):
        ax.plot(series["time"], series[key] * 1e3, label=f"{label} (controller_state)")
        ax.axhline(result[f"offline_{key}_nm"] * 1e3, color="0.4", linestyle="--",
                   linewidth=0.8, label=f"offline after {result['cycles']} cycles")
        for entry in result["per_cycle"]:
            ax.axvline(entry["end_time_s"], color="0.7", linestyle=":", linewidth=0.8)
        if on.size:
            ax.axvspan(on[0], on[-1], color="0.92", label="adapt on (~/set_adapt)")
        ax.set_ylabel(f"{label} (mN m)")
        ax.legend(loc="best", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[1].set_xlabel("sim time (s); dotted: end of each reversal cycle")
    axes[0].set_title(f"adaptation of the break-away torques ({result['mode']}, "
                      f"{result['cycles']} reversal cycles, from the bag)")
    path = plots / "adaptation.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
