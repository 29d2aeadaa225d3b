"""``emps_plant_report``: print the plant's derived figures (:mod:`emps_plant_sim.report`).

Prints a table of the resonance frequency of the linear model, the motor torque range, the
largest friction torque (break-away, or sliding at the reference profile's peak velocity) and
its share of the motor torque (the paper: about 30 %), the torque that holds 150 N on the
carriage, the encoder resolution and the sample period. ``--json`` writes the same figures,
``--plots`` the friction characteristic (paper fig. 2) and the Bode plot of the mechanics.

Exit status: 0 on success, 2 on bad parameters (the message names the parameter).
"""

from __future__ import annotations

import argparse
import sys

from emps_control.config import load_config, load_plant_params
from emps_plant_sim.params import PlantParamError
from emps_plant_sim.report import format_table, plant_figures, write_plots

from .cli import write_outputs


def main(argv=None) -> int:
    """Print the plant figures; optionally write them as JSON and plot them."""
    parser = argparse.ArgumentParser(
        prog="emps_plant_report", description="Derived figures of the simulated EMPS plant.")
    parser.add_argument("--params", action="append", default=[], metavar="FILE",
                        help="ROS 2 parameter file overriding config/plant.yaml (repeatable)")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON to FILE")
    parser.add_argument("--plots", metavar="DIR", help="write the PNG plots to DIR")
    args = parser.parse_args(argv)
    try:
        params = load_plant_params(overrides=args.params)
        reference = load_config("reference", "reference_generator", args.params)
        peak_velocity = float(reference["peak_velocity"])
        figures = plant_figures(params, peak_velocity)
    except PlantParamError as err:
        print(f"emps_plant_report: {err}", file=sys.stderr)
        return 2
    except (ValueError, OSError, KeyError, TypeError) as err:
        print(f"emps_plant_report: bad parameters: {err}", file=sys.stderr)
        return 2
    print(format_table(figures, peak_velocity))
    return write_outputs("emps_plant_report", args.json, figures,
                         args.plots and (lambda: write_plots(params, peak_velocity, args.plots)))


if __name__ == "__main__":
    sys.exit(main())
