"""MuJoCo's own rate and Gymnasium's, for comparison with `ara3c bench --env NAME --env-only`.

Usage: python scripts/mujoco_speed.py [STEPS]   (needs gymnasium==1.4.0, mujoco==3.17.0, imageio)

Per task, on one thread: MuJoCo's C rollout (`mujoco.rollout`, physics only: random controls held
for the frame skip, no resets, one trajectory of STEPS env steps), and Gymnasium's `env.step`
with random actions and a reset at each episode end. Prints env steps per second.
"""

import sys
import time

import gymnasium as gym
import mujoco
import numpy as np
from mujoco import rollout

TASKS = ["InvertedPendulum-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"]


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 30000
    print(f"mujoco {mujoco.__version__}, gymnasium {gym.__version__}, {steps} env steps")
    for task in TASKS:
        env = gym.make(task)
        u = env.unwrapped
        m, d = u.model, mujoco.MjData(u.model)
        skip = u.frame_skip
        rng = np.random.default_rng(0)
        lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
        ctrl = rng.uniform(lo, hi, size=(steps, m.nu)).repeat(skip, axis=0)[None]
        state = np.empty((1, mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
        mujoco.mj_getState(m, d, state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        t = time.perf_counter()
        rollout.rollout(m, d, state, ctrl)
        physics = steps / (time.perf_counter() - t)
        env.reset(seed=0)
        actions = rng.uniform(lo, hi, size=(steps, m.nu))
        t = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        gymnasium_rate = steps / (time.perf_counter() - t)
        print(f"{task}: mujoco.rollout (physics only) {physics / 1e3:.1f}k steps/s; "
              f"Gymnasium env.step {gymnasium_rate / 1e3:.1f}k steps/s")


if __name__ == "__main__":
    main()
