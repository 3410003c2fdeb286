"""The library's files: atomic writes, checksums beside model files, and loading that never runs the file's code."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from tempo_sb3 import VLAPolicy
from tempo_sb3.model_files import atomic_write_bytes, checksum_path, load_torch, save_torch
from tempo_sb3.policies import load_model


@pytest.fixture(scope="module")
def small_policy():
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)
    th.manual_seed(0)
    policy = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8,
                       backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1), expert_kwargs=dict(width=8))
    obs, _ = env.reset(options={"chain": 0})
    env.close()
    return policy, obs


class _RunsCode:
    """Pickles as a call to Path.touch: loading it with plain pickle would create the marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return type(self.marker).touch, (self.marker,)


def test_a_saved_policy_carries_its_checksum_and_predicts_the_same_after_loading(small_policy, tmp_path):
    policy, obs = small_policy
    path = tmp_path / "policy.pt"
    policy.save(path)
    digest, name = checksum_path(path).read_text().split()
    assert name == "policy.pt" and len(digest) == 64  # sha256sum's format
    loaded = load_model(path)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], policy.predict(obs, deterministic=True)[0])


def test_loading_never_runs_code_from_the_file(small_policy, tmp_path):
    marker = tmp_path / "ran"
    evil = tmp_path / "evil.pt"
    th.save({"state_dict": {}, "data": _RunsCode(marker)}, evil)
    with pytest.raises(ValueError, match="evil.pt cannot be loaded safely"):
        load_torch(evil)
    with pytest.raises(ValueError, match="evil.pt"):
        load_model(evil)
    assert not marker.exists()
    pickle.loads(pickle.dumps(_RunsCode(marker)))  # the same object under plain pickle does run: the test can fail
    assert marker.exists()


def test_a_changed_file_fails_its_checksum(small_policy, tmp_path):
    policy, _ = small_policy
    path = tmp_path / "policy.pt"
    policy.save(path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10  # one bit flipped in the middle of the weights
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="does not match its checksum in policy.pt.sha256"):
        load_model(path)


def test_a_truncated_file_without_a_checksum_gives_one_clear_error(tmp_path):
    path = save_torch({"step": 3, "weights": th.ones(1000)}, tmp_path / "checkpoint.pt")
    assert load_torch(path)["step"] == 3
    checksum_path(path).unlink()
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(ValueError, match="checkpoint.pt cannot be loaded safely"):
        load_torch(path)
    with pytest.raises(ValueError, match="does not exist"):
        load_torch(tmp_path / "missing.pt")


def test_an_interrupted_write_leaves_the_old_file_whole(tmp_path):
    path = atomic_write_bytes(tmp_path / "result.json", b'{"avg_len": 1.0}')

    def dies_halfway(f):
        f.write(b'{"avg_')
        raise KeyboardInterrupt

    from tempo_sb3.model_files import atomic_write

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, dies_halfway)
    assert path.read_bytes() == b'{"avg_len": 1.0}'
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]  # no temporary file left behind
