"""Records MuJoCo trajectories from Gymnasium itself for `ara3c env replay` (tests/mujoco.rs).

Usage: python record_mujoco.py OUT.jsonl [STEPS]

For each task and seed: `env.reset(seed=...)`, the state right after reset (qpos, qvel), then
actions drawn from the seed, small (uniform in the action box) and large (up to 3x the box,
which MuJoCo's ctrlrange clamps and the control cost does not), until termination or STEPS.
Each line holds the inputs (name, env, qpos, qvel, actions) and Gymnasium's outputs (mujoco,
obs0, obs, rewards, terminated).
"""

import json
import sys

import gymnasium as gym
import mujoco
import numpy as np

TASKS = ["InvertedPendulum-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"]


def main():
    out_path = sys.argv[1]
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 200
    lines = []
    for task in TASKS:
        for seed, scale in [(0, 1.0), (1, 1.0), (2, 3.0), (3, 0.1)]:
            env = gym.make(task)
            obs0, _ = env.reset(seed=seed)
            u = env.unwrapped
            qpos = u.data.qpos.copy().tolist()
            qvel = u.data.qvel.copy().tolist()
            rng = np.random.default_rng(100 + seed)
            high = env.action_space.high.astype(np.float64)
            case = {
                "name": f"{task}-seed{seed}-x{scale:g}",
                "env": task,
                "qpos": qpos,
                "qvel": qvel,
                "actions": [],
                "mujoco": mujoco.__version__,
                "obs0": np.asarray(obs0, dtype=np.float64).tolist(),
                "obs": [],
                "rewards": [],
                "terminated": [],
            }
            for _ in range(steps):
                a = rng.uniform(-scale, scale, size=high.shape) * high
                obs, reward, terminated, truncated, _ = env.step(a)
                case["actions"].append(a.tolist())
                case["obs"].append(np.asarray(obs, dtype=np.float64).tolist())
                case["rewards"].append(float(reward))
                case["terminated"].append(bool(terminated))
                if terminated or truncated:
                    break
            lines.append(json.dumps(case))
            env.close()
    with open(out_path, "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
