"""Shared output of the benchmark scripts: one JSON line, or aligned `key: value` lines on stderr."""

from __future__ import annotations

import json
import sys


def emit(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>26}: {v}", file=sys.stderr)
