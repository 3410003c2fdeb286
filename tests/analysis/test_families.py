"""Per-family successes (analysis/families.py) on hand-made evaluation results."""

from __future__ import annotations

import json

import pytest

from analysis.families import FAMILIES, family_counts, family_table, main
from envs.evaluation import ChainResult, summarize
from envs.tasks import TASKS


def test_every_task_is_in_exactly_one_family():
    members = [t for tasks in FAMILIES.values() for t in tasks]
    assert sorted(members) == sorted(TASKS)


def test_counts_follow_the_chains(tmp_path):
    # chain 0 completes open_drawer and push_red_block_left, then fails turn_on_led; chain 1 fails its first subtask
    chains = [ChainResult(0, ("open_drawer", "push_red_block_left", "turn_on_led", "stack_block", "close_drawer"), 2),
              ChainResult(1, ("move_slider_left", "open_drawer", "turn_on_led", "stack_block", "close_drawer"), 0)]
    summary = summarize(chains)
    counts = family_counts(summary, "x")
    assert counts["articulated"] == (1, 2) and counts["push"] == (1, 1) and counts["lights"] == (0, 1)
    assert counts["stack"] == (0, 0) and counts["rotate"] == (0, 0)
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(summary))
    headers, rows = family_table([path])
    assert headers == ["family", "eval.json"]
    assert dict((r[0], r[1]) for r in rows)["articulated"] == "1/2 (50 %)"
    assert rows[-1] == ["Avg. Len.", "1.000"]


def test_a_file_without_per_task_is_refused(tmp_path, capsys):
    path = tmp_path / "bare.json"
    path.write_text(json.dumps({"n_chains": 1, "avg_len": 0.0, "sr": [0, 0, 0, 0, 0]}))
    with pytest.raises(SystemExit):
        main([str(path)])
    assert "per_task" in capsys.readouterr().err
