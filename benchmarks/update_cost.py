#!/usr/bin/env python
"""TEMPO's cost per critic update and its replay memory per transition, side by side with SB3's TD3.

    python benchmarks/update_cost.py --rounds 200

Cost: each algorithm's ``train()`` is timed on a pre-filled buffer, interleaved in one run (these machines are
shared and noisy: the ratios are what to read), with one torch thread. Per critic update:
- TEMPO: one round = N_s semantic + N_a action critic updates, with their delayed actor steps (5:1);
- SB3 TD3 with the same network sizes: SB3's own ``TD3.train()``, its critic [256, 256] on (h, a) as TEMPO's, its
  actor the same VLA modules (projection + flow expert, swapped into ``policy.actor.mu`` and its target);
- SB3 TD3 with its default-shaped MLP actor [256, 256] (what a plain TD3 costs);
- FlowerRL: one critic update on (h, a) with the same VLA modules (our single loop).
Target: TEMPO / (SB3 TD3, same networks) <= 1.15x.
Memory: bytes per transition of TEMPO's two buffers (h, z, a; optimize_memory_usage) against an SB3
DictReplayBuffer of the env's own observations (what TD3 with ``MultiInputPolicy`` would keep). Target >= 50x.
"""

from __future__ import annotations

import argparse
import copy
import time

import gymnasium as gym
import numpy as np
import torch as th
from rich.console import Console
from rich.table import Table
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.logger import configure

import envs  # noqa: F401
from tempo_sb3 import TEMPO, FlowerRL, VLAPolicy
from tempo_sb3.buffers import bytes_per_transition
from tempo_sb3.td3_loop import ProjectedExpert


def fill(buffer, n: int, rng: np.random.Generator) -> None:
    for _ in range(n):
        obs = rng.standard_normal(buffer.obs_shape).astype(np.float32)[None]
        act = rng.uniform(-1, 1, buffer.action_dim).astype(np.float32)[None]
        buffer.add(obs, obs, act, np.array([float(rng.random() < 0.05)]), np.array([rng.random() < 0.03]), [{}])


def build(obs_mode: str, batch_size: int, n_fill: int):
    env = gym.make("CalvinReplica-D-v0", obs_mode=obs_mode, action_chunk=10)
    policy = VLAPolicy(env.observation_space, env.action_space, None, backbone=obs_mode)
    path = f"/tmp/update_cost_{obs_mode}.pt"
    policy.save(path)
    rng = np.random.default_rng(0)
    common = dict(pretrained=path, buffer_size=n_fill + 10, batch_size=batch_size, actor_warmup_steps=0, seed=0)
    tempo = TEMPO("VLAPolicy", env, update_ratio="5:1", **common)
    flower = FlowerRL("VLAPolicy", env, **common)
    for model in (tempo, flower):
        for buffer in model.buffers.values():
            fill(buffer, n_fill, np.random.default_rng(0))
    h_dim, a_dim = int(np.prod(tempo.h_shape)), int(np.prod(tempo.a_shape))
    flat = gym.make("Pendulum-v1")
    flat.observation_space = gym.spaces.Box(-np.inf, np.inf, (h_dim,), np.float32)
    flat.action_space = gym.spaces.Box(-1, 1, (a_dim,), np.float32)
    td3 = TD3("MlpPolicy", flat, buffer_size=n_fill + 10, batch_size=batch_size, seed=0,
              policy_kwargs=dict(net_arch=[256, 256]))
    td3_vla = TD3("MlpPolicy", flat, buffer_size=n_fill + 10, batch_size=batch_size, seed=0,
                  policy_kwargs=dict(net_arch=[256, 256]))
    for actor in (td3_vla.policy.actor, td3_vla.policy.actor_target):
        actor.mu = th.nn.Sequential(th.nn.Unflatten(1, tempo.h_shape),
                                    ProjectedExpert(*copy.deepcopy((policy.projection, policy.expert))),
                                    th.nn.Flatten(1))
    td3_vla.policy.actor_target.load_state_dict(td3_vla.policy.actor.state_dict())
    td3_vla.actor.optimizer = th.optim.Adam(td3_vla.policy.actor.parameters(), lr=3e-5)
    td3_vla._create_aliases()
    for model in (td3, td3_vla):
        fill(model.replay_buffer, n_fill, np.random.default_rng(0))
    for model in (tempo, flower, td3, td3_vla):
        model.set_logger(configure(None, []))
    return env, tempo, flower, td3, td3_vla


def time_per_critic_update(model, rounds: int, critic_updates_per_round: int, batch_size: int) -> float:
    start = time.perf_counter()
    model.train(gradient_steps=rounds, batch_size=batch_size)
    return (time.perf_counter() - start) / (rounds * critic_updates_per_round)


def memory_table(console: Console, tempo: TEMPO) -> None:
    table = Table(title="replay memory per transition")
    for column in ("observations", "TEMPO (D_S + D_A)", "DictReplayBuffer", "ratio"):
        table.add_column(column, justify="right")
    ours = sum(bytes_per_transition(b) for b in tempo.buffers.values())
    for label, kwargs in (("rgb 64² + 64² (default)", dict(static_resolution=64, gripper_resolution=64)),
                          ("rgb 200² + 84² (CALVIN)", dict(static_resolution=200, gripper_resolution=84))):
        env = gym.make("CalvinReplica-D-v0", obs_mode="rgb", action_chunk=10, **kwargs)
        theirs = DictReplayBuffer(1000, env.observation_space, env.action_space)
        per = (sum(a.nbytes for a in theirs.observations.values()) * 2 + theirs.actions.nbytes
               + theirs.rewards.nbytes + theirs.dones.nbytes + theirs.timeouts.nbytes) / 1000
        table.add_row(label, f"{ours / 1024:.1f} KiB", f"{per / 1024:.1f} KiB", f"{per / ours:.1f}x")
        env.close()
    console.print(table)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=200, help="train() rounds per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved measurements per algorithm")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--obs-mode", choices=("state", "rgb"), default="state", help="backbone (sets h's size)")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    console = Console()
    env, tempo, flower, td3, td3_vla = build(args.obs_mode, args.batch_size, 5000)
    per_round = tempo.n_action_updates + tempo.n_semantic_updates
    models = {"TEMPO 5:1": (tempo, per_round), "SB3 TD3 (same networks)": (td3_vla, 1), "FlowerRL": (flower, 1),
              "SB3 TD3 (MLP actor)": (td3, 1)}
    times = {name: [] for name in models}
    for _ in range(args.repeats):  # interleaved, so that load changes hit all alike
        for name, (model, per) in models.items():
            times[name].append(time_per_critic_update(model, args.rounds, per, args.batch_size))
    table = Table(title=f"cost per critic update (batch {args.batch_size}, h {tempo.h_shape}, 1 thread, median "
                        f"of {args.repeats})")
    for column in ("algorithm", "ms / critic update", "vs SB3 TD3 (same networks)"):
        table.add_column(column, justify="right")
    base = float(np.median(times["SB3 TD3 (same networks)"]))
    for name, values in times.items():
        table.add_row(name, f"{1000 * np.median(values):.2f}", f"{np.median(values) / base:.2f}x")
    console.print(table)
    memory_table(console, tempo)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
