"""The end every console tool shares: the JSON and plots it was asked for, or a clear failure.

A tool that has computed its result must not end in a traceback because ``--json`` or
``--plots`` names a folder that does not exist or cannot be written: the folder is created,
and an unwritable one is one line on stderr and exit code 1 (2 stays "bad input").
"""

from __future__ import annotations

import json
import pathlib
import sys
from collections.abc import Callable, Iterable


def write_outputs(tool: str, json_path: str | None, document,
                  write_plots: Callable[[], Iterable] | None = None) -> int:
    """Write ``document`` to ``json_path`` and run ``write_plots``; return the exit code."""
    try:
        if json_path:
            path = pathlib.Path(json_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
        for written in (write_plots() if write_plots else ()):
            print(f"wrote {written}", file=sys.stderr)
    except OSError as err:
        print(f"{tool}: cannot write the output: {err}", file=sys.stderr)
        return 1
    return 0
