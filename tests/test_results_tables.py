"""The README's result tables are what the committed results files give (explore_viz.experiments.results_tables)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from explore_viz.experiments.results_tables import cell, main, regenerate, stale_tables

ROOT = Path(__file__).resolve().parents[1]


def test_readme_tables_match_the_committed_results() -> None:
    assert stale_tables(ROOT / "README.md") == [], (
        "README.md's result tables differ from policies/results/: run "
        "python -m explore_viz.experiments.results_tables")
    assert "<!-- results:main -->" in (ROOT / "README.md").read_text()


def test_rounding_is_half_up_on_the_written_figure() -> None:
    assert cell(182.45, 1) == "182.5"  # format(182.45, ".1f") gives 182.4: the float lies below
    assert cell(0.25, 3) == "0.250"
    assert cell(1.0, 2) == "1.00"
    assert cell(None, 1) == "—"


def _folder(tmp_path: Path, steps: float) -> Path:
    results = tmp_path / "policies" / "results"
    results.mkdir(parents=True)
    summary = {name: {"n_steps_mean": steps, "jaccard_mean": 0.1, "robustness": 1.0}
               for name in ("policies/case1", "policies/case2", "policies/case3", "policies/case4", "frontier",
                            "coordinated")}
    (results / "results.json").write_text(json.dumps({"summary": summary}))
    return tmp_path


def test_a_changed_figure_is_found_and_rewritten_between_the_markers_only(tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    base = _folder(tmp_path, 100.0)
    readme = base / "README.md"
    readme.write_text("intro\n<!-- results:main -->\nold table\n<!-- /results -->\noutro\n")
    assert stale_tables(readme) == ["main"]
    assert main(["--file", str(readme), "--check"]) == 1
    assert "table 'main' differs" in capsys.readouterr().err
    assert main(["--file", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("intro\n<!-- results:main -->\n| policy | steps to 90 % | 𝒥 | robustness |\n")
    assert "| policies/case4 | 100.0 | 0.100 | 1.00 |\n" in text
    assert "| paper, case 4 | 454.3 | 0.250 | 0.86 |\n<!-- /results -->\noutro\n" in text
    assert stale_tables(readme) == [] and main(["--file", str(readme), "--check"]) == 0
    _folder(tmp_path / "other", 100.1)
    (tmp_path / "other" / "README.md").write_text(text)
    assert stale_tables(tmp_path / "other" / "README.md") == ["main"]


def test_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = _folder(tmp_path, 100.0)
    with pytest.raises(ValueError, match="no such table"):
        regenerate("<!-- results:nope -->\n<!-- /results -->\n", base)
    (base / "README.md").write_text("no markers\n")
    assert main(["--file", str(base / "README.md")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
