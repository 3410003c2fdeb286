"""The demonstration recorder (envs/demos/, record.py) and evaluate.py's expert policy and worker processes."""

from __future__ import annotations

import json
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from envs import demos
from envs.demos import recorder
from envs.experts import SKILLS, ScriptedExpert
from tempo_sb3 import recordings

ROOT = Path(__file__).resolve().parents[2]
SMALL = dict(static_resolution=32, gripper_resolution=32, subtasks_per_episode=2, progress=False)


def _shards(directory: Path) -> dict:
    return {p.name: recordings.load_shard(p) for p in sorted(directory.glob("shard_*.npz"))}


def _assert_same_recording(a: Path, b: Path) -> None:
    sa, sb = _shards(a), _shards(b)
    assert sa.keys() == sb.keys() and sa
    for name in sa:
        for key in (*demos.FRAME_KEYS, "seg_start", "seg_end", "seg_task", "seg_success", "scene", "start_stream",
                    "start_index"):
            np.testing.assert_array_equal(sa[name][key], sb[name][key], err_msg=f"{name}: {key}")
        assert sa[name]["segments"] == sb[name]["segments"]
    assert demos.read_manifest(a)["shards"] == demos.read_manifest(b)["shards"]


def test_shard_reads_back_identical_and_replays(tmp_path):
    env = recorder._make_env("D", 32, 32)
    episode = demos.record_play_episode(env, ScriptedExpert(env), demos.TrainStarts(env), "D", 0, seed=5,
                                        subtasks=3, noise=1.0, skills=frozenset(SKILLS), resolutions=(32, 32))
    env.close()
    assert len(episode) > 0 and episode.segments
    size = demos.write_shard(tmp_path / "shard_000000.npz", episode)
    assert size == (tmp_path / "shard_000000.npz").stat().st_size
    shard = recordings.load_shard(tmp_path / "shard_000000.npz")

    # Read back == the frames collected in memory.
    for key in demos.FRAME_KEYS:
        np.testing.assert_array_equal(shard[key], np.asarray(episode.frames[key]), err_msg=key)
    assert shard["rgb_static"].dtype == np.uint8 and shard["rgb_static"].shape[1:] == (32, 32, 3)
    assert shard["robot_obs"].shape == (len(episode), 15) and shard["scene_obs"].shape == (len(episode), 24)
    assert shard["rel_actions"].shape == (len(episode), 7) and np.abs(shard["rel_actions"]).max() <= 1.0
    assert shard["segments"] == [asdict(s) for s in episode.segments]
    assert shard["scene"] == "D" and shard["episode"] == 0
    assert (shard["start_stream"], shard["start_index"]) == episode.start
    # Segments tile the frames; with noise=1 every segment that lasted past the perturbation is flagged.
    bounds = [(s["start"], s["end"]) for s in shard["segments"]]
    assert bounds[0][0] == 0 and bounds[-1][1] == len(episode)
    assert all(e == s2 for (_, e), (s2, _) in zip(bounds, bounds[1:]))
    for seg in shard["segments"]:
        assert seg["perturbed"] == bool(shard["perturbed"][seg["start"]:seg["end"]].any())
    assert shard["perturbed"].any()

    # Replaying the recorded actions from the recorded start reproduces every frame: frame t is the observation
    # before action t, and the actions are the ones the env executed.
    env = recorder._make_env("D", 32, 32)
    assert demos.TrainStarts(env).goto(shard["start_stream"], shard["start_index"]) == episode.start_state
    for seg in shard["segments"]:
        obs, _ = env.start_task(seg["task"], seg["instruction"])
        for t in range(seg["start"], seg["end"]):
            for key in ("rgb_static", "rgb_gripper", "robot_obs", "scene_obs"):
                np.testing.assert_array_equal(obs[key], shard[key][t], err_msg=f"frame {t}: {key}")
            obs, _, terminated, _, _ = env.step(shard["rel_actions"][t])
        assert terminated == seg["success"]
    env.close()


def test_interrupted_recording_resumes_to_the_same_data(tmp_path):
    # In one scene, so that the uninterrupted run records episode 1 in the env that recorded episode 0, and the
    # resumed run in a fresh env.
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    demos.record(whole, ["D"], episodes=2, seed=1, noise=0.5, **SMALL)
    # Stopped after one episode, then the same command with the full count.
    demos.record(resumed, ["D"], episodes=1, seed=1, noise=0.5, **SMALL)
    assert [e["file"] for e in demos.read_manifest(resumed)["shards"]] == ["shard_000000.npz"]
    demos.record(resumed, ["D"], episodes=2, seed=1, noise=0.5, **SMALL)
    _assert_same_recording(whole, resumed)

    # A shard lost from disk (still in the manifest) and a half-written temporary file: rerun re-records it.
    (resumed / "shard_000001.npz").unlink()
    (resumed / ".shard_000001.npz.tmp").write_bytes(b"partial")
    manifest = demos.record(resumed, ["D"], episodes=2, seed=1, noise=0.5, **SMALL)
    _assert_same_recording(whole, resumed)
    assert not list(resumed.glob(".*.tmp"))
    assert manifest["totals"]["shards"] == 2 and manifest["totals"]["frames"] == sum(
        e["frames"] for e in manifest["shards"])

    # iter_segments yields every segment's frames.
    segments = list(recordings.iter_segments(resumed))
    assert len(segments) == manifest["totals"]["segments"]
    for seg in segments:
        assert len(seg["rel_actions"]) == seg["end"] - seg["start"] == len(seg["rgb_static"])

    # Another config in the same folder is refused, naming what differs.
    with pytest.raises(ValueError, match="another config.*noise"):
        demos.record(resumed, ["D"], episodes=2, seed=1, noise=0.1, **SMALL)


def test_target_reference_recording_is_its_own_config(tmp_path):
    target = demos.record(tmp_path / "target", ["D"], episodes=1, seed=2, noise=0.0, expert_reference="target",
                          **SMALL)
    tcp = demos.record(tmp_path / "tcp", ["D"], episodes=1, seed=2, noise=0.0, **SMALL)  # the default
    assert "expert_reference" not in target["config"]  # recordings made before the option resume unchanged
    assert tcp["config"]["expert_reference"] == "tcp" and tcp["totals"]["successful_segments"] > 0
    first = [next(recordings.iter_segments(tmp_path / name))["rel_actions"] for name in ("target", "tcp")]
    assert not np.array_equal(*[a[:20] for a in first])  # same episode, other actions
    with pytest.raises(ValueError, match="another config.*expert_reference"):
        demos.record(tmp_path / "tcp", ["D"], episodes=1, seed=2, noise=0.0, expert_reference="target", **SMALL)
    with pytest.raises(ValueError, match="expert_reference must be one of .*got 'joints'"):
        demos.record(tmp_path / "other", ["D"], episodes=1, expert_reference="joints", **SMALL)


def test_policy_driven_segments_start_with_the_policy_then_the_expert(tmp_path):
    import hashlib

    import gymnasium as gym

    from tempo_sb3.policies import load_model

    policy_path = ROOT / "checkpoints" / "sft_markov_abc_bottleneck" / "policy.pt"
    with pytest.raises(ValueError, match="trained under action_reference='clamped'; this recording uses 'target'"):
        demos.record(tmp_path / "run", ["D"], episodes=1, perturb_policy=policy_path, load_policy=load_model, **SMALL)
    assert not (tmp_path / "run" / demos.MANIFEST).exists()
    # the committed base's env: its observations (the layout) and its action reference, with the expert it learnt
    driven_by = dict(perturb_policy=policy_path, load_policy=load_model, action_reference="clamped", layout_obs=True,
                     expert="markov")
    manifest = demos.record(tmp_path / "run", ["D"], episodes=1, seed=4, noise=0.0, perturb_probability=1.0,
                            **driven_by, **SMALL)
    assert manifest["config"]["perturb_policy"] == dict(
        sha256=hashlib.sha256(policy_path.read_bytes()).hexdigest()[:16], probability=1.0)
    segments = list(recordings.iter_segments(tmp_path / "run"))
    assert segments and all(seg["success"] for seg in segments)
    for seg in segments:  # the policy's steps come first, then the expert's, which are SFT targets
        flagged = seg["perturbed"]
        driven = int(flagged.sum())
        assert flagged[:driven].all() and not flagged[driven:].any()
        # the base may finish a short subtask itself before its 10-60 steps are up
        low, high = demos.POLICY_STEPS
        assert low <= driven <= high or driven == len(flagged) < high
    assert any(seg["perturbed"].sum() < len(seg["perturbed"]) for seg in segments)  # the expert took over somewhere
    with pytest.raises(ValueError, match="another config.*perturb_policy"):
        demos.record(tmp_path / "run", ["D"], episodes=1, seed=4, noise=0.0, perturb_probability=0.5, **driven_by,
                     **SMALL)
    with pytest.raises(ValueError, match="perturb_probability=0: expected a probability in \\(0, 1\\]"):
        demos.record(tmp_path / "other", ["D"], episodes=1, perturb_probability=0, **driven_by, **SMALL)
    with pytest.raises(ValueError, match="does not exist"):
        demos.record(tmp_path / "other", ["D"], episodes=1, perturb_policy=tmp_path / "none.pt",
                     load_policy=load_model, **SMALL)
    # The benchmark loads no policy: without a loader, a policy file is refused before anything is recorded.
    with pytest.raises(ValueError, match="perturb_policy needs load_policy.*python record.py"):
        demos.record(tmp_path / "other", ["D"], episodes=1, perturb_policy=policy_path, **SMALL)
    assert not (tmp_path / "other" / demos.MANIFEST).exists()

    class DepthPolicy:  # needs an observation the recording does not give
        observation_space = gym.spaces.Dict({"depth_static": gym.spaces.Box(0, 1, (32, 32))})

    driver = demos.PolicyDriver(DepthPolicy(), 0.5)
    with pytest.raises(ValueError, match="needs observations .*depth_static"):
        driver.check(gym.spaces.Dict({"robot_obs": gym.spaces.Box(-1, 1, (15,))}))


def test_task_mode_records_successful_demos(tmp_path):
    task = "open_drawer" if "open_drawer" in SKILLS else sorted(SKILLS)[0]
    manifest = demos.record(tmp_path, ["A", "C"], tasks=[task], demos=2, seed=0, noise=0.0, **SMALL)
    assert manifest["config"]["mode"] == "task" and manifest["totals"]["shards"] == 2
    assert [e["scene"] for e in manifest["shards"]] == ["A", "C"]  # scenes alternate over the demonstrations
    for entry in manifest["shards"]:
        assert [(s["task"], s["success"], s["start"]) for s in entry["segments"]] == [(task, True, 0)]
        assert entry["segments"][0]["end"] == entry["frames"] > 0


def test_prerequisites_are_the_shortest_paths():
    state = dict(led=0, lightbulb=0, slider="right", drawer="closed", red_block="table", blue_block="slider_left",
                 pink_block="slider_right", grasped=0)
    skills = {"open_drawer", "lift_red_block_table", "lift_blue_block_table", "place_in_drawer"}
    assert demos.prerequisite_paths(state, "open_drawer", skills) == [()]
    assert demos.prerequisite_paths(state, "place_in_drawer", skills) == [("open_drawer", "lift_red_block_table")]
    # The pink block lies behind the door: reaching it needs move_slider_left, which has no skill here.
    assert demos.prerequisite_paths(state, "lift_pink_block_slider", skills) == []
    assert demos.prerequisite_paths(state, "lift_pink_block_slider", skills | {"move_slider_left"}) == [
        ("move_slider_left",)]


def test_side_effects_on_fixtures_update_the_tracked_state():
    after_lift = dict(led=0, lightbulb=1, slider="right", drawer="open", red_block="grasped", blue_block="table",
                      pink_block="slider_left", grasped=1)

    def segment(also):
        return demos.Segment(0, 10, "lift_red_block_table", "", True, False, also)

    assert demos.side_effects(after_lift, segment(["close_drawer", "rotate_blue_block_left"])) == ["close_drawer"]
    assert demos.side_effects(after_lift, segment(["open_drawer", "turn_on_lightbulb"])) == []  # already so
    assert demos.side_effects(after_lift, segment(["turn_off_lightbulb", "move_slider_left"])) == [
        "turn_off_lightbulb", "move_slider_left"]
    synced = demos.with_side_effects(after_lift, segment(["turn_off_lightbulb", "move_slider_left", "close_drawer"]))
    assert synced == {**after_lift, "lightbulb": 0, "slider": "left", "drawer": "closed"}


@pytest.mark.parametrize("argv, message", [
    (["--scenes", "E", "--episodes", "1"], "unknown scene 'E'"),
    (["--task", "fly_away", "--demos", "3"], "unknown task 'fly_away'"),
    (["--episodes", "0"], "episodes must be a positive int, got 0"),
    (["--episodes", "-2"], "episodes must be a positive int, got -2"),
    (["--episodes", "1", "--subtasks-per-episode", "0"], "subtasks_per_episode must be a positive int"),
    (["--task", "open_drawer", "--demos", "0"], "demos must be a positive int, got 0"),
    (["--task", "open_drawer"], "--task needs --demos"),
    ([], "give --episodes"),
    (["--episodes", "1", "--static-resolution", "8"], "static_resolution=8: expected an int in \\[16, 512\\]"),
    (["--episodes", "1", "--gripper-resolution", "1024"], "gripper_resolution=1024"),
    (["--episodes", "1", "--noise", "1.5"], "noise=1.5: expected a probability"),
    (["--episodes", "1", "--seed", "-1"], "seed must be a non-negative int"),
    (["--episodes", "1", "--perturb-no-prelude"], "go with --perturb-policy"),
])
def test_bad_arguments_give_one_clear_error(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        demos.parse_args([*argv, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert not (tmp_path / "out" / demos.MANIFEST).exists()


def test_perturb_policy_needs_record_py(tmp_path, capsys, monkeypatch):
    # python -m envs.demos has no policy loader: --perturb-policy is a usage error pointing at record.py ...
    policy_path = ROOT / "checkpoints" / "sft_markov_abc_bottleneck" / "policy.pt"
    argv = ["--episodes", "1", "--out", str(tmp_path / "out"), "--perturb-policy", str(policy_path)]
    with pytest.raises(SystemExit) as exit_info:
        demos.parse_args(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--perturb-policy needs a policy loader" in err and "run `python record.py`" in err
    # ... which passes tempo_sb3.policies.load_model (a bad probability is refused once the policy is loaded).
    import record

    assert record.main([*argv, "--perturb-probability", "0"]) == 1
    assert "perturb_probability=0.0: expected a probability" in capsys.readouterr().err
    assert record.main([*argv[:-1], str(tmp_path / "none.pt")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "out" / demos.MANIFEST).exists()


def test_unwritable_out_is_refused_before_recording(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    for out in (blocker, blocker / "sub"):
        with pytest.raises(SystemExit):
            demos.parse_args(["--episodes", "1", "--out", str(out)])
        assert f"out='{out}'" in capsys.readouterr().err
        with pytest.raises(ValueError, match="out="):
            demos.record(out, ["D"], episodes=1)


# --- evaluate.py -----------------------------------------------------------------------------------------------------
@pytest.fixture()
def evaluate_module(monkeypatch):
    from tempo_cli import evaluate

    return evaluate


def test_evaluate_workers_give_the_same_table(evaluate_module, tmp_path):
    tables = {}
    for workers in (1, 2):
        path = tmp_path / f"w{workers}.json"
        argv = ["--policy", "random", "--n-chains", "3", "--obs-mode", "state", "--workers", str(workers),
                "--json", str(path), "--no-progress", "--seed", "4"]
        assert evaluate_module.main(argv) == 0
        tables[workers] = json.loads(path.read_text())
    assert tables[1] == tables[2]
    assert set(tables[1]) >= {"avg_len", "sr", "per_task"} and len(tables[1]["sr"]) == 5


def test_evaluate_on_validation_chains_runs_the_training_generators_chains(evaluate_module, tmp_path):
    path = tmp_path / "val.json"
    argv = ["--policy", "random", "--n-chains", "2", "--obs-mode", "state", "--validation-seed", "3", "--json",
            str(path), "--no-progress"]
    assert evaluate_module.main(argv) == 0
    table = json.loads(path.read_text())
    assert (table["chains"], table["validation_seed"]) == ("validation", 3)
    import envs

    # a random policy fails every first subtask: what was attempted is the validation chains' first tasks
    assert set(table["per_task"]) == {c.tasks[0] for c in envs.make_chains(1000, seed=3)[:2]}


def test_expert_task_without_skill_is_a_failed_subtask(evaluate_module, monkeypatch):
    from envs.evaluation import run_chain, summarize

    env = evaluate_module.make_env("D", "state", None)
    policy = evaluate_module.make_policy("expert", 0, env)
    first = env.unwrapped.eval_chains[0].tasks[0]
    if first in SKILLS:
        monkeypatch.delitem(SKILLS, first)  # the shared table ScriptedExpert reads
    result = run_chain(env, policy, 0)
    env.close()
    assert (result.successes, result.steps, result.unsupported) == (0, [0], first)
    summary = summarize([result])
    assert summary["unsupported"] == {first: 1} and summary["per_task"][first] == {"success_rate": 0.0, "count": 1}


def test_evaluate_arguments(evaluate_module, capsys):
    args = evaluate_module.parse_args(["--policy", "expert"])
    assert (args.obs_mode, args.action_chunk, args.workers) == ("state", 1, 1)
    args = evaluate_module.parse_args(["--policy", "random"])
    assert (args.obs_mode, args.action_chunk) == ("rgb", 10)
    assert evaluate_module.parse_args(["--policy", "expert", "--obs-mode", "rgb"]).obs_mode == "rgb"
    assert evaluate_module.parse_args(["--policy", "expert", "--expert-reference", "tcp"]).expert_reference == "tcp"
    args = evaluate_module.parse_args(["--policy", "expert", "--expert", "markov", "--action-reference", "clamped"])
    assert (args.expert, args.action_reference, args.expert_reference) == ("markov", "clamped", None)
    assert evaluate_module.parse_args(["--policy", "random"]).action_reference == "target"  # CALVIN's
    for argv, message in ((["--policy", "expert", "--action-chunk", "10"], "the expert acts on the 7-D env"),
                          (["--policy", "random", "--expert-reference", "tcp"], "is for --policy expert"),
                          (["--workers", "0"], "--workers must be a positive int"),
                          (["--policy", "random", "--expert", "markov"], "is for --policy expert"),
                          (["--policy", "expert", "--expert", "markov", "--expert-reference", "tcp"],
                           "the Markov expert computes from the observation"),
                          (["--validation-seed", "-1"], "--validation-seed must be a non-negative int, got -1"),
                          (["--env", "BlockSlide-v0", "--validation-seed", "0"], "use --first-seed")):
        with pytest.raises(SystemExit):
            evaluate_module.parse_args(argv)
        assert message in capsys.readouterr().err


def test_a_model_brings_its_env_options_to_the_evaluation(evaluate_module, tmp_path, capsys):
    """A policy trained under the clamped reference on layout frames is evaluated in that env, and a contradicting
    flag is refused."""
    import gymnasium as gym
    import torch as th

    from tempo_sb3 import VLAPolicy

    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10, layout_obs=True)
    th.manual_seed(0)
    policy = VLAPolicy(env.observation_space, env.action_space, None, latent_dim=8, env_options={
        "action_reference": "clamped"}, backbone_kwargs=dict(token_dim=8, hidden=16, state_tokens=1),
        expert_kwargs=dict(width=8))
    policy.save(str(tmp_path / "p.pt"))
    args = evaluate_module.parse_args(["--model", str(tmp_path / "p.pt")])
    assert (args.action_reference, args.layout_obs) == ("clamped", True)
    made = evaluate_module.make_env("D", args.obs_mode, args.action_chunk, None, "eval", 0, args.action_reference,
                                    args.layout_obs)
    assert made.unwrapped.robot.action_reference == "clamped" and "layout_obs" in made.observation_space.spaces
    with pytest.raises(SystemExit):
        evaluate_module.parse_args(["--model", str(tmp_path / "p.pt"), "--action-reference", "tcp"])
    assert "the model was built for clamped" in capsys.readouterr().err
