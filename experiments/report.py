"""Turn a sweep directory into Table I (Markdown + CSV) and Fig. 8 (PNG).

    python experiments/report.py multirun/table1 [--out results/]

Prints the table and, as its last line, one JSON object keyed by task and method.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gtn_torch.errors import GtnInputError
from gtn_torch.reporting import report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    parser.add_argument(
        "sweep_dir", type=Path, help="a sweep directory of experiments/run.py (holds summary.json files)"
    )
    parser.add_argument("--out", type=Path, default=None, help="where to write table1.md/.csv and fig8.png")
    args = parser.parse_args(argv)
    try:
        result = report(args.sweep_dir, args.out)
    except GtnInputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = args.out or args.sweep_dir
    print((out / "table1.md").read_text())
    print(f"wrote {out / 'table1.md'}, {out / 'table1.csv'}, {out / 'fig8.png'}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
