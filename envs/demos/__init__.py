"""Demonstration recorder: CALVIN-style play data from the scripted expert, and per-task demonstration sets.

Play data (long-horizon, as CALVIN's teleoperated play)::

    python -m envs.demos --scenes A B C --episodes 200 --out data/play_abc --seed 0 \\
        --static-resolution 64 --gripper-resolution 64 --subtasks-per-episode 8 --noise 0.3

Per-task demonstrations (e.g. CALVIN-style "60 demonstrations per task")::

    python -m envs.demos --task place_in_drawer --demos 60 --scenes D --out data/place_in_drawer
    python -m envs.demos --task all --demos 60 --scenes D --out data/demos_d

Policy-driven ("DAgger") play data needs a policy loader, which the benchmark does not have: ``python record.py``
takes the same arguments plus ``--perturb-policy POLICY.pt``.

One job per module: ``episodes`` (one play episode or demonstration), ``recorder`` (a recording, ``record``), ``perturbation`` (how the expert is
perturbed, ``PolicyDriver``), ``format`` (shards and manifest, written atomically), ``cli`` (the command line).
"""

from envs.demos.cli import main, parse_args
from envs.demos.format import (FORMAT, FRAME_KEYS, MANIFEST, Episode, Segment, add_shard, check_out_dir,
                               read_manifest, shard_name, write_manifest, write_shard)
from envs.demos.perturbation import (IDLE_ACTION, IDLE_STEPS, NOISE_ONSET, NOISE_STD, NOISE_STEPS, POLICY_STEPS,
                                     PUSH_SPEED, Perturbation, PolicyDriver, drive_expert, perturbed_action)
from envs.demos.episodes import (MAX_ATTEMPTS, MAX_PREREQUISITES, SCENES, TrainStarts, feasible_tasks, keyed_rng,
                                 prerequisite_paths, record_play_episode, record_task_demo, run_segment,
                                 side_effects, stream_seed, with_side_effects)
from envs.demos.recorder import record, record_episodes, resume_recording, validate

__all__ = [
    "FORMAT", "FRAME_KEYS", "IDLE_ACTION", "IDLE_STEPS", "MANIFEST", "MAX_ATTEMPTS", "MAX_PREREQUISITES",
    "NOISE_ONSET", "NOISE_STD", "NOISE_STEPS", "POLICY_STEPS", "PUSH_SPEED", "SCENES", "Episode", "Perturbation",
    "PolicyDriver", "Segment", "TrainStarts", "add_shard", "check_out_dir", "drive_expert", "feasible_tasks",
    "keyed_rng", "main", "parse_args", "perturbed_action", "prerequisite_paths", "read_manifest", "record",
    "record_episodes", "record_play_episode", "record_task_demo", "resume_recording", "run_segment", "shard_name",
    "side_effects", "stream_seed", "validate", "with_side_effects", "write_manifest", "write_shard",
]
