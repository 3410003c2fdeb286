"""Gymnasium + PyBullet replica of the CALVIN benchmark (scenes A-D).

    import gymnasium as gym, envs
    env = gym.make("CalvinReplica-D-v0", obs_mode="state", action_chunk=10)

and of the paper's two real-robot tasks (envs/realworld.py): ``BlockSlide-v0``, ``CarRetrieval-v0``.
"""

import gymnasium as gym

from envs.chains import Chain, make_chains
from envs.tasks import CALVIN_TASKS, completed_tasks, is_task_success, validate_tasks

# Gymnasium's passive env checker is left out: after a reset that raised (a bad option, say) it kept refusing every
# later step with a TypeError of its own, even after a good reset. Its checks run in the tests instead
# (tests/envs/test_env.py: Gymnasium's and SB3's check_env), and the envs check their own inputs.
CHECKER = dict(disable_env_checker=True)

SCENE_NAMES = ("A", "B", "C", "D")
ENV_IDS = tuple(f"CalvinReplica-{scene}-v0" for scene in SCENE_NAMES)

for _scene, _env_id in zip(SCENE_NAMES, ENV_IDS):
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point="envs.calvin:make_calvin_env", kwargs={"scene": _scene}, **CHECKER)

REALWORLD_TASKS = ("block_slide", "car_retrieval")
REALWORLD_ENV_IDS = ("BlockSlide-v0", "CarRetrieval-v0")
for _task, _env_id in zip(REALWORLD_TASKS, REALWORLD_ENV_IDS):
    if _env_id not in gym.registry:
        gym.register(id=_env_id, entry_point="envs.realworld:make_realworld_env", kwargs={"task": _task}, **CHECKER)

__all__ = ["CALVIN_TASKS", "Chain", "ENV_IDS", "REALWORLD_ENV_IDS", "REALWORLD_TASKS", "SCENE_NAMES",
           "completed_tasks", "is_task_success", "make_chains", "validate_tasks"]
