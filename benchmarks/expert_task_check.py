import numpy as np, gymnasium as gym, envs, sys
from envs.experts import ScriptedExpert
task = sys.argv[1]; scene = sys.argv[2] if len(sys.argv) > 2 else "D"
env = gym.make(f"CalvinReplica-{scene}-v0", obs_mode="state")
chains = envs.make_chains(1000)
ks = [i for i, c in enumerate(chains) if c.tasks[0] == task][:int(sys.argv[3]) if len(sys.argv)>3 else 5]
exp = ScriptedExpert(env); wins = 0
for k in ks:
    obs, info = env.reset(options={"chain": k}); exp.reset()
    for t in range(360):
        obs, r, te, tr, info = env.step(exp(obs))
        if te or tr: break
    wins += te
    print(k, task, "success" if te else "FAIL", info["steps"], obs["scene_obs"][:4].round(3))
print(f"{task} {scene}: {wins}/{len(ks)}")
