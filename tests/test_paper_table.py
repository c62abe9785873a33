from explore_viz.learn.paper import PAPER_TABLE5, markdown_table


def test_markdown_table_rows_and_missing_values():
    md = markdown_table({"frontier": {"n_steps_mean": 233.0, "n_steps_std": 19.1, "jaccard_mean": 0.21,
                                      "jaccard_std": 0.04, "d_shared_mean": 5831.75, "d_shared_std": 57.76,
                                      "robustness": 1.0},
                         "random": {"n_steps_mean": float("nan"), "robustness": 0.0}})
    lines = md.strip().splitlines()
    assert len(lines) == 2 + 2 + len(PAPER_TABLE5)
    assert lines[2] == "| frontier | 233.00 | 19.10 | 0.210 | 0.040 | 5831.8 | 57.8 | 1.00 |"
    assert lines[3].startswith("| random | — | — |") and lines[3].endswith("| 0.00 |")
    assert "| paper case 4 | 454.33 | 184.85 | 0.250 | 0.050 | 574.4 | 116.5 | 0.86 |" in lines
