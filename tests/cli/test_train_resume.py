"""train.py --checkpoint-freq: a TEMPO run killed after a checkpoint continues, rerun with the same command, in its
own folder, to its own budget, with its counters and buffers (tempo_sb3/resume.py)."""

from __future__ import annotations

import json
import sys

import pytest

import envs  # noqa: F401
from tempo_sb3 import TEMPO
from tempo_sb3 import resume



class Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs (rl-zoo3 catches only KeyboardInterrupt)."""


@pytest.fixture()
def train_module(monkeypatch):
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    from tempo_cli import train

    return train


def command(policy, logs, *extra):
    return ["--algo", "tempo", "--pretrained", str(policy), "-n", "60", "--checkpoint-freq", "20", "-f", str(logs),
            "--save-replay-buffer", "--hyperparams", "learning_starts:10", "batch_size:8", "buffer_size:500", *extra]


def kill_after_checkpoint(monkeypatch, step: int):
    write = resume.write_checkpoint

    def write_then_die(model, *args, **kwargs):
        written = write(model, *args, **kwargs)
        if model.num_timesteps >= step:
            raise Killed
        return written

    monkeypatch.setattr(resume, "write_checkpoint", write_then_die)


def test_a_killed_run_continues_from_its_newest_checkpoint(train_module, tiny_sft_policy, tmp_path, monkeypatch,
                                                           capsys):
    logs = tmp_path / "logs"
    run = logs / "tempo" / "CalvinReplica-D-v0_1"
    with monkeypatch.context() as patch:
        kill_after_checkpoint(patch, 40)
        with pytest.raises(Killed):
            train_module.main(command(tiny_sft_policy, logs))
    checkpoints = resume.complete_checkpoints(run / "resume")
    assert [path.name for path in checkpoints] == ["step_0000000020", "step_0000000040"]
    assert not (run / "CalvinReplica-D-v0.zip").exists()
    assert json.loads((run / "command.json").read_text())["finished"] is False

    assert train_module.main(command(tiny_sft_policy, logs)) == 0
    assert "from step 40" in capsys.readouterr().err
    assert sorted(path.name for path in (logs / "tempo").iterdir()) == ["CalvinReplica-D-v0_1"]  # its own folder
    model = TEMPO.load(run / "CalvinReplica-D-v0.zip")
    # the budget and the counters of one uninterrupted 60-step run: learning_starts (10) did not apply again
    assert model.num_timesteps == 60 and int(model.action.critic_updates) == 50
    model.load_replay_buffer(run / "replay_buffer.pkl")
    assert all(buffer.size() == 60 for buffer in model.buffers.values())  # the 40 before the kill are kept
    assert json.loads((run / "command.json").read_text())["finished"] is True
    assert not (run / "resume").exists()  # a finished run drops its checkpoints


def test_another_command_or_a_finished_run_starts_a_new_folder(train_module, tiny_sft_policy, tmp_path,
                                                                monkeypatch):
    logs = tmp_path / "logs"
    with monkeypatch.context() as patch:
        kill_after_checkpoint(patch, 20)
        with pytest.raises(Killed):
            train_module.main(command(tiny_sft_policy, logs))
    assert train_module.main([*command(tiny_sft_policy, logs), "--seed", "3"]) == 0  # not the same run
    assert TEMPO.load(logs / "tempo" / "CalvinReplica-D-v0_2" / "CalvinReplica-D-v0.zip").num_timesteps == 60
    assert not (logs / "tempo" / "CalvinReplica-D-v0_1" / "CalvinReplica-D-v0.zip").exists()


def test_a_partly_written_checkpoint_is_never_resumed(tmp_path):
    folder = tmp_path / "resume"
    (folder / ".step_0000000040.partial").mkdir(parents=True)
    (folder / "step_0000000030").mkdir()  # the rename happens last, so a checkpoint without its files is foreign
    (folder / "step_0000000030" / "model.zip").write_bytes(b"")
    assert resume.complete_checkpoints(folder) == []
    run = tmp_path / "Env-v0_1"
    run.mkdir()
    resume.mark_run(run, "abc")
    (run / "resume").symlink_to(folder)
    assert resume.find_resumable(tmp_path, "Env-v0", "abc") is None


def test_the_checkpoint_interval_is_checked(train_module, capsys):
    with pytest.raises(SystemExit):
        train_module.parse_args(["--algo", "tempo", "--checkpoint-freq", "0"])
    assert "--checkpoint-freq" in capsys.readouterr().err
