"""Stable-Baselines3 PPO on ara3c's pendulum as a Gymnasium environment (needs PyTorch and SB3).

    pip install stable-baselines3 gymnasium ./python
    python examples/sb3_ppo_pendulum.py [--steps 100000] [--adversary RUN]

`ara3c.gym.make("pendulum-v1")` is a plain `gymnasium.Env` (the Rust pendulum underneath, the
same dynamics as Gymnasium's Pendulum-v1), so any Gymnasium learner trains on it; with
`--adversary RUN` a frozen adversary from an ara3c run pushes on every step. PPO uses
SB3's tuned Pendulum hyperparameters (rl-baselines3-zoo). Prints the deterministic mean return
over 20 episodes before and after training, and the wall time. docs/deploy.md quotes its output.
"""

import argparse
import time

import numpy as np

import ara3c.gym
from stable_baselines3 import PPO


def mean_return(model, env, episodes=20):
    returns = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--adversary", default=None)
    a = p.parse_args()
    env = ara3c.gym.make("pendulum-v1", adversary=a.adversary)
    # rl-baselines3-zoo's hyperparameters for Pendulum-v1 (one environment instead of four).
    model = PPO("MlpPolicy", env, n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10,
                ent_coef=0.0, learning_rate=1e-3, clip_range=0.2, use_sde=True,
                sde_sample_freq=4, seed=0, verbose=0)
    before = mean_return(model, env)
    t = time.monotonic()
    model.learn(total_timesteps=a.steps)
    wall = time.monotonic() - t
    after = mean_return(model, env)
    print(f"PPO on ara3c.gym pendulum-v1: {a.steps} steps in {wall:.0f} s ({a.steps / wall:.0f} steps/s); "
          f"deterministic mean return over 20 episodes: {before:.1f} before, {after:.1f} after")


if __name__ == "__main__":
    main()
