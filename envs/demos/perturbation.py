"""How the recorder perturbs the scripted expert, and the loop that steps it.

Noise injection: with probability ``--noise`` per segment, at a random step in [0, 60) the expert is perturbed for
5-15 steps, either Gaussian noise (std 0.5) on its 6 arm dimensions (the expert keeps running underneath), or a
random push (a constant 0.5 action in a random direction, mostly sideways or up; the expert is paused). The gripper
command is never perturbed, so a held block is not dropped by the noise itself. The expert then continues; it
re-reads the state every step, so it corrects. The executed actions are recorded and the perturbed frames flagged.

Policy-driven segments ("DAgger"): given a policy (``--perturb-policy POLICY.pt`` of ``python record.py``, play
mode), a share ``--perturb-probability`` of the segments is first driven by that policy for 10-60 steps (flagged as
perturbed) before the expert takes over: the expert's corrections then start from the states the policy itself
reaches, which is what DAgger gathers (here the expert takes over rather than labelling the policy's own steps). The
expert starts its skill over, prelude included, unless ``--perturb-no-prelude`` makes it take over mid-skill. With
``--dagger`` (true DAgger, Markov expert only) a driven segment is the policy's from its first step to its last, and
the expert labels every frame it visits (``expert_actions`` in the shard); a driven segment's frames are flagged
perturbed (what ran was not the expert's), and its success is the policy's. The benchmark loads no policy itself: ``PolicyDriver`` takes a loaded one (anything with SB3's ``predict`` and an
``observation_space``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from envs.calvin import EP_LEN

if TYPE_CHECKING:
    from envs.demos.format import Episode

NOISE_ONSET = 60  # a perturbation starts at a step drawn in [0, NOISE_ONSET) of its segment
NOISE_STEPS = (5, 15)  # its length, inclusive
NOISE_STD = 0.5  # Gaussian kind: std on the 6 arm dimensions (1 unit = 2 cm or 0.05 rad per step)
PUSH_SPEED = 0.5  # push kind: constant xyz action of this norm (1 cm per step)
IDLE_STEPS = 45  # a segment fails once the expert's arm action has been ~0 (below IDLE_ACTION) this many steps
IDLE_ACTION = 1e-3
POLICY_STEPS = (10, 60)  # policy-driven perturbation: the policy acts for this many steps (inclusive) from the start


def perturbed_action(noise_plan, perturbed: bool, expert, obs: dict, rng: np.random.Generator) -> np.ndarray:
    """The action the env executes at a recorded step: while a policy drives, its action (the expert is paused);
    during a push the expert is paused too (its last gripper command, robot_obs' last entry, is kept); during
    jitter, noise on the expert's motion; clipped to [-1, 1]."""
    if perturbed and noise_plan.driver is not None:
        action = np.asarray(noise_plan.driver(obs), dtype=np.float64)
    elif perturbed and noise_plan.push:
        action = np.concatenate([noise_plan.direction, np.zeros(3), [obs["robot_obs"][-1]]])
    else:
        action = np.array(expert(obs), dtype=np.float64)
        if perturbed:
            action[:6] += rng.normal(0.0, NOISE_STD, 6)
    return np.clip(action, -1.0, 1.0).astype(np.float32)


class PolicyDriver:
    """A policy that drives the first steps of some segments (``--perturb-policy``), so that the expert's
    corrections start from states that policy reaches: DAgger's idea, with the expert taking over instead of
    labelling. ``policy`` has SB3's ``predict`` and an ``observation_space`` whose keys the recording's observation
    holds (a state VLAPolicy, or an rgb one at the recording's resolutions); its chunks are played one row a step."""

    def __init__(self, policy, probability: float, prelude: bool = True, whole_segment: bool = False):
        if isinstance(probability, bool) or not isinstance(probability, (int, float)) or not 0 < probability <= 1:
            raise ValueError(f"perturb_probability={probability!r}: expected a probability in (0, 1]")
        self.policy, self.probability, self.rows = policy, float(probability), []
        self.prelude = bool(prelude)  # False: the expert takes over mid-skill, without opening and rising first
        self.whole_segment = bool(whole_segment)  # DAgger: the policy drives the whole segment, the expert labels
        self.keys = list(policy.observation_space.spaces)

    def check_reference(self, action_reference: str) -> None:
        """A policy trained under one relative-action reference (a VLAPolicy's ``env_options``) means other motions
        under another: refused before anything is recorded. A policy that declares no ``env_options`` (not a
        VLAPolicy) is taken as it is."""
        options = getattr(self.policy, "env_options", None)
        if options is None:
            return
        wanted = options.get("action_reference", "target")
        if wanted != action_reference:
            raise ValueError(f"the perturbing policy was trained under action_reference={wanted!r}; this recording "
                             f"uses {action_reference!r} (record with --action-reference {wanted})")

    def check(self, observation_space) -> None:
        ours = observation_space.spaces
        wrong = {k: s.shape for k, s in self.policy.observation_space.spaces.items()
                 if k not in ours or ours[k].shape != s.shape}
        if wrong:
            raise ValueError(f"the perturbing policy needs observations {wrong} that this recording does not give "
                             f"(it gives {({k: v.shape for k, v in ours.items()})})")

    def reset(self) -> None:
        self.rows = []

    def __call__(self, obs: dict) -> np.ndarray:
        if not self.rows:
            chunk = self.policy.predict({k: obs[k] for k in self.keys}, deterministic=True)[0]
            self.rows = list(np.asarray(chunk, np.float64).reshape(-1, 7))
        return self.rows.pop(0)


class Perturbation:
    """Where and how one segment's expert is perturbed (drawn up front, so every segment draws alike). With a
    ``driver``, a segment is first driven by it (with its probability) and otherwise perturbed as without one."""

    def __init__(self, rng: np.random.Generator, probability: float, driver: PolicyDriver | None = None):
        self.driver = None
        if driver is not None and rng.random() < driver.probability:  # drawn only with a driver: old data unchanged
            self.driver, self.active, self.onset = driver, True, 0
            self.length = EP_LEN if driver.whole_segment else int(rng.integers(POLICY_STEPS[0], POLICY_STEPS[1] + 1))
            self.push = False
            driver.reset()
            return
        self.active = bool(rng.random() < probability)
        self.onset = int(rng.integers(NOISE_ONSET))
        self.length = int(rng.integers(NOISE_STEPS[0], NOISE_STEPS[1] + 1))
        self.push = bool(rng.random() < 0.5)
        direction = rng.normal(size=3)
        if direction[2] < 0:  # mostly sideways or up: a push straight down only rams the table
            direction[2] *= 0.25
        self.direction = PUSH_SPEED * direction / max(np.linalg.norm(direction), 1e-9)

    def covers(self, step: int) -> bool:
        return self.active and self.onset <= step < self.onset + self.length


def drive_expert(env, expert, obs: dict, noise_plan: Perturbation, rng: np.random.Generator,
                 episode: Episode | None, idle_steps: int | None = None) -> tuple[bool, bool]:
    """Step the (perturbed) expert from ``obs`` until the env terminates (success) or truncates, EP_LEN steps
    pass, or, with ``idle_steps``, its arm has stood still that long (the skill ended or stalled without the
    oracle firing). Each step's frame goes to ``episode`` (None: not recorded), with a Markov expert (one that
    ``labels``: its action is a function of the frame) its own action there too. Returns (success, perturbed_any)."""
    perturbed_any, idle = False, 0
    labels = getattr(expert, "labels", False)
    for step in range(EP_LEN):
        perturbed = noise_plan.covers(step)
        label = np.clip(expert(obs), -1.0, 1.0).astype(np.float32) if labels else None
        action = label if labels and not perturbed else perturbed_action(noise_plan, perturbed, expert, obs, rng)
        if episode is not None:
            episode.add(obs, action, perturbed, label)
        perturbed_any |= perturbed
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return bool(terminated), perturbed_any
        idle = 0 if perturbed or np.abs(action[:6]).max() >= IDLE_ACTION else idle + 1
        if idle_steps is not None and idle >= idle_steps:
            break
    return False, perturbed_any
