"""Turn sweep directories into Table I (JSON, Markdown, CSV) and Fig. 8 (PNG), and the README's table.

    python experiments/report.py multirun/table1 multirun/table1_tmp --out docs/results --readme README.md
    python experiments/report.py --from docs/results/table1.json --readme README.md   # README table only
    python experiments/report.py multirun/gtn_only --keep-from docs/results/table1.json --out docs/results

``table1.json`` holds one entry per (task, method) with its seed list, ``n_test`` and every metric's mean
and 95% half-width; the README's table (between ``<!-- table1:begin -->`` and ``<!-- table1:end -->``) is
generated from it. Prints the table and, as its last line, one JSON object
``{task: {method: autonomous success}}``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

from gtn_torch.errors import GtnInputError
from gtn_torch.reporting import markdown_from_results, replace_marked_section, report


def machine() -> str:
    import os

    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, no GPU"


def code_commit(sweep_dir: Path) -> str | None:
    """The commit of the checkout the sweep ran in (the sweep directory lies inside it), if any."""
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(sweep_dir), "rev-parse", "HEAD"], capture_output=True, text=True)
    except OSError:
        return None
    return out.stdout.strip() or None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("sweep_dirs", type=Path, nargs="*", help="sweep directories of experiments/run.py")
    parser.add_argument("--out", type=Path, default=None, help="where to write table1.json/.md/.csv and fig8.png")
    parser.add_argument("--from", dest="from_json", type=Path, default=None, help="an existing table1.json")
    parser.add_argument("--readme", type=Path, default=None, help="rewrite this file's marked table1 section")
    parser.add_argument(
        "--keep-from",
        type=Path,
        default=None,
        help="an earlier table1.json: its (task, method) entries the sweeps do not rerun are kept, marked",
    )
    parser.add_argument("--wall-s", type=float, default=None, help="the grid's wall time, recorded in the meta")
    args = parser.parse_args(argv)
    try:
        if args.from_json is not None:
            results = json.loads(args.from_json.read_text())
        elif args.sweep_dirs:
            meta = {
                "command": "python experiments/report.py " + " ".join(sys.argv[1:] if argv is None else argv),
                "machine": machine(),
                # one commit per sweep directory (sweeps may run from different checkouts)
                "code_commit": code_commit(args.sweep_dirs[0]),
                "code_commits": {str(d): code_commit(d) for d in args.sweep_dirs},
            }
            if args.wall_s is not None:
                meta["grid_wall_s"] = args.wall_s
            keep = json.loads(args.keep_from.read_text()) if args.keep_from is not None else None
            results = report(args.sweep_dirs, args.out, meta=meta, keep=keep)
        else:
            parser.error("give sweep directories or --from table1.json")
        table = markdown_from_results(results)
        if args.readme is not None:
            args.readme.write_text(replace_marked_section(args.readme.read_text(), "table1", table))
    except (GtnInputError, OSError, json.JSONDecodeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(table)
    if args.from_json is None:
        out = args.out or args.sweep_dirs[0]
        print(f"wrote {out / 'table1.json'}, table1.md, table1.csv, fig8.png")
    summary: dict = {}
    for e in results["entries"]:
        summary.setdefault(e["task"], {})[e["method"]] = e["metrics"]["test_autonomous_success"]["mean"]
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
