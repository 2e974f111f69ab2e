"""The same expert policy object on the simulator and on the rig: a one-line change.

python examples/swap_sim_for_rig.py

The rig here is the simulated one (a physics world seen through a simulated camera and
driven by projector images); on hardware the devices are ``OpenCVCamera(0)``,
``PygameProjector(display=1)`` and a saved ``RigCalibration`` (docs/rig.md).
"""

import oet_gym
from oet_agents.policy import make_policy
from oet_gym.rig import SimulatedRig

TASK = dict(bead_counts=(2, 2, 2), grid_shape=(16, 16), max_steps=40)
SEED = 0
policy = make_policy("cbs")  # one policy object for both


def run(env):
    observations, infos = env.reset(seed=SEED)
    policy.reset(seed=SEED)
    steps = 0
    while env.agents:
        observations, _, _, _, infos = env.step(policy.act(observations, infos))
        steps += 1
    status = env.snapshot.status.tolist()
    env.close()
    return steps, sum(s == 1 for s in status), len(status)


devices = SimulatedRig(seed=SEED, **TASK).devices()  # camera, projector, stage, calibration

for name in ("simulator", "rig"):
    if name == "simulator":
        env = oet_gym.parallel_env(**TASK)
    else:
        env = oet_gym.rig_env(**devices, **TASK)  # <- the one line that changes
    steps, arrived, n = run(env)
    print(f"{name:9s}: {arrived}/{n} beads arrived in {steps} steps")
