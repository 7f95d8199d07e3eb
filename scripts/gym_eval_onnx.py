"""Evaluates exported ara3c policies in Gymnasium's own environments, deterministically.

Usage: gym_eval_onnx.py ENV_ID EPISODES MODEL.onnx...

Each model (`ara3c export --policy RUN --onnx MODEL.onnx`: it reads the raw observation and
writes the action) plays EPISODES episodes of `gymnasium.make(ENV_ID)` (reset seeds 0..EPISODES-1),
with no ara3c code in the loop. Prints one JSON object per model: its mean return, the returns,
and the episode lengths; then, over the models (e.g. one per training seed), the mean of the
models' means with a 95 % t interval.

Needs: gymnasium, mujoco (the version ara3c links) and onnxruntime.
"""

import json
import math
import sys

import gymnasium as gym
import numpy as np
import onnxruntime as ort

# Two-sided 97.5 % quantiles of Student's t for 1..30 degrees of freedom.
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
        2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def evaluate(env_id, episodes, path):
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    name = session.get_inputs()[0].name
    env = gym.make(env_id)
    returns, lengths = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        total, steps, done = 0.0, 0, False
        while not done:
            action = session.run(None, {name: obs[None, :].astype(np.float32)})[0][0]
            obs, reward, terminated, truncated, _ = env.step(action.astype(np.float64))
            total += reward
            steps += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(steps)
    return {"model": path, "mean": float(np.mean(returns)), "returns": returns,
            "lengths": lengths}


def main():
    env_id, episodes = sys.argv[1], int(sys.argv[2])
    means = []
    for path in sys.argv[3:]:
        r = evaluate(env_id, episodes, path)
        means.append(r["mean"])
        print(json.dumps(r))
    n = len(means)
    mean = float(np.mean(means))
    half = T975[n - 2] * float(np.std(means, ddof=1)) / math.sqrt(n) if n > 1 else float("nan")
    print(json.dumps({"env": env_id, "models": n, "episodes_each": episodes,
                      "mean_of_means": mean, "ci95": [mean - half, mean + half]}))


if __name__ == "__main__":
    main()
