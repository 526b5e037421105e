"""Committed results obey the protocol (docs/evaluation.md): report seeds only, enough of them, and the
README's Table I is exactly the one generated from docs/results/table1.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from gtn_torch.reporting import markdown_from_results, marked_section

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
PROTOCOL = yaml.safe_load((ROOT / "configs" / "protocol" / "default.yaml").read_text())


def _seed_lists(doc):
    """Every list under a key named ``seeds`` / ``demo_seeds`` anywhere in a JSON document."""
    if isinstance(doc, dict):
        for key, value in doc.items():
            if key in ("seeds", "demo_seeds") and isinstance(value, list):
                yield key, value
            else:
                yield from _seed_lists(value)
    elif isinstance(doc, list):
        for item in doc:
            yield from _seed_lists(item)


@pytest.mark.parametrize("path", sorted(RESULTS.rglob("*.json")), ids=lambda p: str(p.relative_to(RESULTS)))
def test_every_committed_result_comes_from_report_seeds(path):
    lists = list(_seed_lists(json.loads(path.read_text())))
    assert lists, f"{path.name} does not record its seeds"
    for key, seeds in lists:
        assert seeds and min(seeds) >= PROTOCOL["report_seed_min"], f"{path.name}: {key} {seeds} has tuning seeds"


def test_no_committed_table_without_its_json():
    """Markdown/CSV tables in docs/results are generated next to a JSON that records their seeds."""
    for table in list(RESULTS.rglob("*.md")) + list(RESULTS.rglob("*.csv")):
        if table.name in ("tuning.md", "README.md"):
            continue  # prose: which setting was chosen on which (tuning) seeds
        assert table.with_suffix(".json").exists(), f"{table.name} has no {table.stem}.json recording its seeds"


def test_table1_has_the_protocol_scale():
    doc = json.loads((RESULTS / "table1.json").read_text())
    methods = {(e["task"], e["method"]): e for e in doc["entries"]}
    for task in ("assembly", "bin_sorting"):
        for method in ("gtn", "ful", "tph", "man"):
            e = methods[(task, method)]
            assert len(e["seeds"]) >= 10 and e["n_test"] >= 50, (task, method)
        tmp = methods.get((task, "tmp"))
        if tmp is not None:
            assert len(tmp["seeds"]) >= 3 and tmp["n_test"] >= 10


def test_readme_table_is_generated_from_table1_json():
    doc = json.loads((RESULTS / "table1.json").read_text())
    readme = (ROOT / "README.md").read_text()
    assert marked_section(readme, "table1") == markdown_from_results(doc), (
        "README's Table I differs from docs/results/table1.json: run "
        "python experiments/report.py --from docs/results/table1.json --readme README.md"
    )
