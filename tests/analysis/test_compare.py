"""Seeds side by side (analysis/compare.py) on hand-made evaluation results."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis.compare import avg_len_standard_error, compare, main, markdown_table, paired_difference
from envs.evaluation import ChainResult, summarize


def evaluation_file(tmp_path, name, scores):
    results = [ChainResult(i, ("open_drawer",) * 5, s) for i, s in enumerate(scores)]
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(summarize(results)))
    return path


def test_standard_error_from_the_sr_columns_equals_the_chains_own():
    scores = [0, 0, 1, 2, 5, 0, 3, 1, 0, 0]
    summary = summarize([ChainResult(i, ("open_drawer",) * 5, s) for i, s in enumerate(scores)])
    assert avg_len_standard_error(summary) == pytest.approx(np.std(scores) / np.sqrt(len(scores)))


def test_groups_average_over_seeds(tmp_path):
    a = evaluation_file(tmp_path, "a", [0, 1, 1, 0])  # 0.5
    b = evaluation_file(tmp_path, "b", [2, 0, 0, 0])  # 0.5
    c = evaluation_file(tmp_path, "c", [3, 1, 0, 0])  # 1.0
    sft, tempo = compare([("SFT", [a]), ("TEMPO", [b, c])])
    assert (sft["runs"], sft["avg_len"], sft["avg_len_std"]) == (1, 0.5, 0.0)
    assert tempo["avg_len"] == pytest.approx(0.75) and tempo["avg_len_std"] == pytest.approx(np.sqrt(0.125))  # ddof 1
    half = 12.7062 * np.sqrt(0.125) / np.sqrt(2)  # t(0.975, 1 degree of freedom) times the s.e. over the two runs
    assert tempo["avg_len_ci95"] == pytest.approx([0.75 - half, 0.75 + half], abs=1e-3)
    assert tempo["avg_lens"] == [0.5, 1.0]
    assert tempo["sr"] == pytest.approx([0.375, 0.25, 0.125, 0.0, 0.0])
    table = markdown_table([sft, tempo])
    assert "| TEMPO | 2 | 37.5% | 25.0% | 12.5% | 0.0% | 0.0% | 0.750 ± 0.354 | [-2.427, 3.927] | 0.500, 1.000 |" in table
    assert "| SFT | 1 | 50.0% | 0.0% | 0.0% | 0.0% | 0.0% | 0.500 | – | 0.500 |" in table


def test_runs_on_different_chain_counts_are_refused(tmp_path):
    a = evaluation_file(tmp_path, "a", [0, 1])
    b = evaluation_file(tmp_path, "b", [0, 1, 2])
    with pytest.raises(ValueError, match="different numbers of chains"):
        compare([("A", [a]), ("B", [b])])


def test_bad_files_give_one_clear_error(tmp_path, capsys):
    other = tmp_path / "trials.json"
    other.write_text(json.dumps({"trials": 20, "success_rate": 0.5}))
    assert main(["--group", "X", str(tmp_path / "missing.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["--group", "X", str(other)]) == 2
    assert "is not a CALVIN chain evaluation" in capsys.readouterr().err


def test_cli_writes_the_rows(tmp_path):
    a = evaluation_file(tmp_path, "a", [0, 1, 1, 0])
    out = tmp_path / "rows.json"
    assert main(["--group", "SFT", str(a), "--markdown", "--json", str(out)]) == 0
    assert json.loads(out.read_text())[0]["avg_len"] == 0.5
    with pytest.raises(SystemExit):
        main(["--group", "lonely"])


def test_a_pair_is_compared_chain_by_chain(tmp_path):
    a = evaluation_file(tmp_path, "a", [1, 2, 0, 3, 1, 0])
    b = evaluation_file(tmp_path, "b", [0, 2, 0, 2, 1, 0])  # A wins two chains by one each
    row = paired_difference(a, b)
    assert row["difference"] == pytest.approx(2 / 6)
    differences = np.array([1, 0, 0, 1, 0, 0])
    assert row["paired_standard_error"] == pytest.approx(differences.std(ddof=1) / np.sqrt(6))
    assert row["paired_standard_error"] < row["unpaired_standard_error"]  # the chains' own difficulty cancels
    assert (row["chains_a_better"], row["chains_b_better"]) == (2, 0)


def test_chains_are_matched_by_id_not_by_position(tmp_path):
    a = evaluation_file(tmp_path, "a", [5, 0, 0])
    summary = json.loads(a.read_text())
    summary["chain_ids"], summary["chain_scores"] = [2, 1, 0], [0, 0, 5]  # the same runs, listed backwards
    b = tmp_path / "b.json"
    b.write_text(json.dumps(summary))
    assert paired_difference(a, b)["difference"] == 0.0


def test_a_pair_needs_per_chain_scores_and_the_same_chains(tmp_path, capsys):
    a = evaluation_file(tmp_path, "a", [0, 1, 2])
    shorter = evaluation_file(tmp_path, "shorter", [0, 1])
    with pytest.raises(ValueError, match="ran different chains"):
        paired_difference(a, shorter)
    old = json.loads(a.read_text())
    del old["chain_scores"], old["chain_ids"]
    old_path = tmp_path / "old.json"
    old_path.write_text(json.dumps(old))
    assert main(["--pair", str(a), str(old_path)]) == 2
    assert "holds no per-chain scores" in capsys.readouterr().err
    assert main(["--pair", str(a), str(a), "--markdown"]) == 0
    assert "| a.json | a.json | 3 | 1.000 | 1.000 | +0.000 | 0.000 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([])


def test_validation_chains_are_never_paired_with_calvins(tmp_path):
    a = evaluation_file(tmp_path, "a", [0, 1, 2])
    validation = json.loads(a.read_text())
    validation.update(chains="validation", validation_seed=0)  # the same chain ids, other chains
    b = tmp_path / "b.json"
    b.write_text(json.dumps(validation))
    with pytest.raises(ValueError, match="ran CALVIN's chains and .* validation chains, seed 0"):
        paired_difference(a, b)
    validation["validation_seed"] = 1
    c = tmp_path / "c.json"
    c.write_text(json.dumps(validation))
    with pytest.raises(ValueError, match="seed 1 .*seed 0|seed 0 .*seed 1"):
        paired_difference(c, b)
    assert paired_difference(b, b)["difference"] == 0.0
