"""Generate doc/parameters.md, the parameter reference, from the nodes' schemas.

``emps_parameter_doc`` writes the file; ``emps_parameter_doc --check`` exits 1 when it is
stale (the test suite runs the check), so the reference cannot drift from the schemas.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from .config import NODES, SOURCE_ROOT, node_schema

DOC = SOURCE_ROOT / "doc" / "parameters.md"   # only in a checkout: an install has no doc/
_HEADER = """# Parameters

Generated from the parameter schemas (`emps_plant_sim/schema/plant_sim.yaml`,
`emps_control/schema/*.yaml`) by `emps_parameter_doc`; do not edit by hand. The values are in
`config/<file>.yaml`. *Settable*: may change at run time (`ros2 param set`); the others are
read-only (give them at start: `-p name:=value` or `--params-file`). An integer is accepted
for a `double`. *(check: name)* marks a relation to other parameters, checked in code by that
named check.
"""


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render() -> str:
    """Return the Markdown reference of every node's parameters."""
    parts = [_HEADER]
    for node, config in NODES.items():
        parts.append(f"\n## {node} (`config/{config}.yaml`)\n\n"
                     "| Parameter | Type | Settable | Rule | Meaning (unit) |\n"
                     "|---|---|---|---|---|\n")
        for rule in node_schema(node).rules.values():
            parts.append(f"| `{rule.name}` | {rule.type} | {'no' if rule.read_only else 'yes'} "
                         f"| {_cell(rule.constraints())} | {_cell(rule.description)} |\n")
    return "".join(parts)


def main(argv=None) -> int:
    """Write doc/parameters.md (or ``--check`` that it is up to date)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if the file differs from the schemas, write nothing")
    parser.add_argument("--output", type=pathlib.Path, default=DOC, help="default: %(default)s")
    args = parser.parse_args(argv)
    if not args.output.parent.is_dir():
        print(f"emps_parameter_doc: no folder {args.output.parent} (not a source checkout?); "
              "give --output", file=sys.stderr)
        return 2
    text = render()
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.is_file() else ""
        if current != text:
            print(f"{args.output} is stale: run emps_parameter_doc", file=sys.stderr)
            return 1
        return 0
    args.output.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
