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
import json
import pathlib
import sys

from emps_control.config import load_config, load_plant_params
from emps_plant_sim.params import PlantParamError
from emps_plant_sim.report import format_table, plant_figures, write_plots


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
    if args.json:
        try:
            path = pathlib.Path(args.json)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
        except OSError as err:
            print(f"emps_plant_report: cannot write {args.json}: {err}", file=sys.stderr)
            return 1
    if args.plots:
        try:
            paths = write_plots(params, peak_velocity, args.plots)
        except OSError as err:
            print(f"emps_plant_report: cannot write the plots: {err}", file=sys.stderr)
            return 1
        for path in paths:
            print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
