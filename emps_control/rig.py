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

The parts: :mod:`rig_params` (parameters, plant mapping), :mod:`rig_data` (recordings),
:mod:`rig_replay`, :mod:`rig_observer`, :mod:`rig_lqg` (the three checks), :mod:`rig_report`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from . import identify
from .cli import write_outputs
from .rig_data import RigData, read_bag, read_record
from .rig_lqg import lqg_table
from .rig_observer import observer_check
from .rig_params import RigParams, load_rig_config, plant_params
from .rig_replay import replay, replay_errors
from .rig_report import PUBLISHED, format_report, write_plots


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
    return write_outputs("emps_rig_replay", args.json, _public(result))


if __name__ == "__main__":
    sys.exit(main())
