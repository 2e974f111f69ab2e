"""The four ways in: Gymnasium, PettingZoo parallel, PettingZoo AEC, a policy on the env.

python examples/quickstart.py
"""

import gymnasium

import oet_gym
from oet_agents import make_policy, run_episode

# Gymnasium: all beads at once (OET-v0) or one bead among obstacles (OETSingle-v0).
env = gymnasium.make("OET-v0", backend="kinematic", bead_counts=(2, 2, 2))
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
print("OET-v0 maps", obs["maps"].shape, "events", info["events"])

# PettingZoo parallel env with a policy that reads only (observations, infos).
par = oet_gym.parallel_env(backend="kinematic", bead_counts=(3, 3, 3), max_steps=80)
metrics = run_episode(par, make_policy("greedy"), seed=0)
print("greedy:", metrics.summary())
metrics = run_episode(par, make_policy("cbs"), seed=0)  # the planning expert
print("cbs:   ", metrics.summary())

# The same loop by hand, on the physics backend.
par = oet_gym.parallel_env(bead_counts=(2, 2, 2), max_steps=20)
policy = make_policy("greedy")
observations, infos = par.reset(seed=1)
while par.agents:
    observations, rewards, terminations, truncations, infos = par.step(
        policy.act(observations, infos)
    )
print("physics episode ended at step", par.snapshot.step)

# AEC (turn-based) view.
aec = oet_gym.env(backend="kinematic", bead_counts=(1, 1, 1), max_steps=5)
aec.reset(seed=0)
for _agent in aec.agent_iter():
    observation, reward, termination, truncation, info = aec.last()
    aec.step(None if termination or truncation else 0)
print("AEC done")
