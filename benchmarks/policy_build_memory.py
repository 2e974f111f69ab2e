"""Peak memory of a process that builds the shipped policy again and again.

PyTorch never frees a traced graph (pytorch/pytorch#35600), so before
``IHVINGAT.compile_for_inference`` reused the graphs of the same weights every build kept
about 20 MB. Each build here loads the shipped policy and runs one step of an 18-bead
episode (which compiles it); ``--no-reuse`` empties the graph cache before every build,
as the code did before, and ``--eager`` builds with ``jit=False``:

    python benchmarks/policy_build_memory.py
    python benchmarks/policy_build_memory.py --no-reuse
    python benchmarks/policy_build_memory.py --eager
"""

from __future__ import annotations

import argparse
import resource

import torch
from _common import machine_info

import oet_gym
from oet_agents import run_episode
from oet_agents.ihvin import model as model_module
from oet_agents.ihvin.policy import IHVINGATPolicy, shipped_checkpoint


def main() -> None:
    """Build the policy ``--builds`` times and print the peak RSS every third build."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--builds", type=int, default=16)
    parser.add_argument("--no-reuse", action="store_true")
    parser.add_argument("--eager", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    m = machine_info()
    print(f"machine: {m['cpu']}, {m['nproc']} CPUs, {m['date']}; {vars(args)}")
    config = {"bead_counts": (6, 6, 6), "backend": "kinematic", "max_steps": 1}
    for k in range(args.builds):
        if args.no_reuse:
            model_module._COMPILED.clear()
        policy = IHVINGATPolicy.load(shipped_checkpoint(), jit=not args.eager)
        env = oet_gym.parallel_env(config)
        run_episode(env, policy, seed=0)
        env.close()
        if k % 3 == 0 or k == args.builds - 1:
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024
            print(f"build {k + 1}: peak RSS {peak} MB", flush=True)


if __name__ == "__main__":
    main()
