"""envs/chain_journal.py and evaluate.py --json: a killed evaluation continues with the chains it finished."""

from __future__ import annotations

import json
import sys

import pytest

from envs.chain_journal import ChainJournal
from envs.evaluation import ChainResult



class Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs."""


def test_a_journal_reads_back_what_it_holds_and_drops_a_torn_line(tmp_path):
    path = tmp_path / "out.json.partial"
    journal = ChainJournal(path, {"scene": "D", "seed": 0})
    journal.add(ChainResult(3, ("open_drawer", "lift_red_block_table"), 1, [40, 360]))
    with open(path, "a") as f:
        f.write('{"chain_id": 4, "tas')  # a kill in the middle of a line
    again = ChainJournal(path, {"scene": "D", "seed": 0})
    assert list(again.finished) == [3] and again.finished[3] == journal.finished[3]
    again.add(ChainResult(5, ("open_drawer",), 0, [360]))  # starts on a line of its own
    assert sorted(ChainJournal(path, {"scene": "D", "seed": 0}).finished) == [3, 5]


def test_a_journal_of_other_settings_is_refused_and_kept(tmp_path):
    path = tmp_path / "out.json.partial"
    ChainJournal(path, {"seed": 0}).add(ChainResult(0, ("open_drawer",), 0, [360]))
    before = path.read_text()
    with pytest.raises(ValueError, match="other settings"):
        ChainJournal(path, {"seed": 1})
    assert path.read_text() == before


def test_a_killed_evaluation_continues_to_the_table_of_an_uninterrupted_one(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    from tempo_cli import evaluate

    def command(out):
        return ["--policy", "random", "--scene", "D", "--n-chains", "3", "--obs-mode", "state", "--workers", "1",
                "--no-progress", "--json", str(out)]

    assert evaluate.main(command(tmp_path / "whole.json")) == 0
    add = ChainJournal.add

    def add_then_die(self, result):
        add(self, result)
        if len(self.finished) == 2:
            raise Killed

    out = tmp_path / "out.json"
    with monkeypatch.context() as patch:
        patch.setattr(ChainJournal, "add", add_then_die)
        with pytest.raises(Killed):
            evaluate.main(command(out))
    assert not out.exists() and len(out.with_name("out.json.partial").read_text().splitlines()) == 3
    capsys.readouterr()
    assert evaluate.main(command(out)) == 0
    assert "2 chains finished" in capsys.readouterr().err
    assert json.loads(out.read_text()) == json.loads((tmp_path / "whole.json").read_text())
    assert not out.with_name("out.json.partial").exists()
