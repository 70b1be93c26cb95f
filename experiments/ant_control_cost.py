"""Why Ant-v5 unlearns at an initial std of 1: its reward terms under the initial policy.

The initial policy's mean is near 0 (last layer x 0.01), so its actions are about
clip(std * n, -1, 1). This drives Ant-v5 with such actions for 10 episodes per initial
log-std and writes the mean per-step control cost, healthy reward and forward reward, and
the episode length, to results/ant_control_cost.md:

    python experiments/ant_control_cost.py
"""

import argparse
import os
import sys

import gymnasium as gym
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = ROOT
import trpo_ou  # atomic_write

OUT = os.path.join(ROOT, "results", "ant_control_cost.md")


def reward_terms(log_std, episodes=10, seed=0):
    """Mean per-step (ctrl, healthy, forward) reward and mean episode length."""
    env, rng = gym.make("Ant-v5"), np.random.default_rng(seed)
    std, act_dim = np.exp(log_std), env.action_space.shape[0]
    terms, lengths = [], []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        sums, n, done = np.zeros(3), 0, False
        while not done:
            _, _, terminated, truncated, info = env.step(
                np.clip(std * rng.standard_normal(act_dim), -1, 1))
            sums += (info["reward_ctrl"], info["reward_survive"], info["reward_forward"])
            n, done = n + 1, terminated or truncated
        terms.append(sums / n)
        lengths.append(n)
    return np.mean(terms, axis=0), np.mean(lengths)


def main():
    header = ("| initial log-std | std | control cost / step | healthy / step | forward / step "
              "| episode length |")
    lines = [header, "|---:|---:|---:|---:|---:|---:|"]
    for log_std in (0.0, -0.5, -1.0):
        (ctrl, healthy, forward), length = reward_terms(log_std)
        lines.append(f"| {log_std:.1f} | {np.exp(log_std):.2f} | {-ctrl:.2f} | {healthy:.2f} "
                     f"| {forward:+.2f} | {length:.0f} |")
    text = ("Ant-v5 under zero-mean actions clip(std * n, -1, 1), 10 episodes each "
            "(experiments/ant_control_cost.py).\n\n" + "\n".join(lines) + "\n")
    try:
        trpo_ou.atomic_write(OUT, lambda f: f.write(text))  # never a half file
    except OSError as e:
        sys.exit(f"ant_control_cost.py: error: {e.strerror or e}: {e.filename}")
    print(text, end="")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.error = lambda message: sys.exit(  # one line
        f"ant_control_cost.py: error: {message} (see --help)")
    p.parse_args()  # no options
    main()
