"""Frames per second of the rig's vision + control loop for 20 beads.

python benchmarks/rig_loop.py [--beads 20] [--frames 300] [--threads 2]

Per frame, what the rig does between two camera frames (RigBackend._frame): bead detection
(Hough + sub-pixel refinement + types), identity tracking, fault checks, PSMC for every
trap, the ring image at projector resolution (1024 × 768). The frames are pre-rendered by
the simulated rig (default optics, 539 × 539 px for the 320 µm workspace) of beads moving
one cell per control period, and played by a ReplayCamera; the projector is a null device.
The camera rate is 30 fps: the loop must keep up with it.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from _common import machine_info, split_counts

import oet_gym
from oet_gym.rig import RigBackend, RigConfig, SimulatedRig
from oet_gym.rig.devices import ReplayCamera


class NullProjector:
    resolution = (1024, 768)

    def show(self, image):
        pass

    def blank(self):
        pass

    def close(self):
        pass


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--beads", type=int, default=20)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--threads", type=int, default=2, help="cv2.setNumThreads")
    args = p.parse_args()
    import cv2

    cv2.setNumThreads(args.threads)
    cfg = oet_gym.make_config(bead_counts=split_counts(args.beads), backend="kinematic")
    env = oet_gym.parallel_env(cfg)
    env.reset(seed=0)
    snap = env.snapshot
    start = snap.bead_positions_um.copy()
    types = np.asarray(snap.agent_types)
    sim = SimulatedRig(cfg, seed=0)
    cal = sim.calibrate()
    # beads drift one cell right and back over the recording (10 µm per 0.5 s)
    n_rec = 60
    frames = []
    for k in range(n_rec):
        shift = 10.0 * np.sin(2 * np.pi * k / n_rec)
        frames.append(sim.render_beads(start + np.array([shift, 0.0]), types, rings=False))
    camera = ReplayCamera(frames, fps=30.0, loop=True)
    backend = RigBackend(cfg, camera, NullProjector(), cal, rig=RigConfig())
    backend.reset(start, types, np.random.default_rng(0))
    targets = start.copy()
    backend._frame(targets)  # warm-up
    times = []
    for k in range(args.frames):
        targets = start + np.array([10.0 * np.sin(2 * np.pi * k / n_rec), 0.0])
        t0 = time.perf_counter()
        backend._frame(targets)
        times.append(time.perf_counter() - t0)
    t = np.array(times)
    faults = sorted({f.kind for f in backend.report.faults})
    result = {
        "beads": args.beads,
        "frames": args.frames,
        "cv2_threads": args.threads,
        "camera_px": list(cal.camera_size),
        "projector_px": list(cal.projector_size),
        "median_ms": round(1e3 * float(np.median(t)), 2),
        "p95_ms": round(1e3 * float(np.percentile(t, 95)), 2),
        "fps_median": round(1.0 / float(np.median(t)), 1),
        "fps_mean": round(len(t) / float(t.sum()), 1),
        "faults": faults,
        "machine": machine_info(),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
