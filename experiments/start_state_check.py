"""Do the final policies depend on where their episodes start?

Scores the final checkpoint of every finished run under results/ twice, with the same
deterministic policy and the same env seeds: once from plain resets (how trpo_ou
evaluates, and how the figures score every variant) and once from the OU warm-up start
states of the strategy's part 1 (T steps of OU actions from a zero action). A policy
trained only from warm-up states may never have seen a robot at rest.

    python experiments/start_state_check.py                # writes results/start_state_check.md
    python experiments/start_state_check.py --episodes 5 --envs Walker2d-v5
"""

import argparse
import glob
import json
import os
import sys

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "experiments")]
from reproduce import last_env_steps  # the same reading of progress.csv

import trpo_ou


def finished(run_dir):
    with open(os.path.join(run_dir, "config.json")) as f:
        return last_env_steps(run_dir) >= json.load(f)["total_steps"]


def score(run_dir, episodes, warmup):
    """Mean deterministic return and length of the run's final policy from plain or warm-up
    starts."""
    cfg, policy, obs_norm = trpo_ou.load_policy(run_dir)
    start = ({"steps": cfg.warmup_steps, "retries": cfg.warmup_retries, "theta": cfg.ou_theta,
              "sigma": cfg.ou_sigma, "dt": cfg.ou_dt, "rng": 0} if warmup else None)
    returns, lengths = trpo_ou.evaluate(trpo_ou.make_env(cfg.env, start), policy, obs_norm,
                                        episodes, cfg.eval_seed)
    return returns.mean(), lengths.mean()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["Walker2d-v5", "Humanoid-v5"])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--out", default=os.path.join(ROOT, "results", "start_state_check.md"))
    args = p.parse_args()
    torch.set_num_threads(1)
    lines = [(f"Final policies, {args.episodes} deterministic episodes each, mean over seeds "
              "(+- std across seeds). Written by experiments/start_state_check.py."), "",
             ("| env | variant | seeds | return from plain resets | from OU warm-up starts "
             "| length from plain resets | from OU warm-up starts |"),
             "|---|---|---:|---:|---:|---:|---:|"]
    for env in args.envs:
        for variant_dir in sorted(glob.glob(os.path.join(ROOT, "results", env, "*"))):
            runs = [r for r in sorted(glob.glob(os.path.join(variant_dir, "seed*", "checkpoint.pt")))
                    if finished(os.path.dirname(r))]
            if not runs:
                continue
            plain = np.array([score(os.path.dirname(r), args.episodes, False) for r in runs])
            warm = np.array([score(os.path.dirname(r), args.episodes, True) for r in runs])
            cells = [f"{x[:, i].mean():.0f} +- {x[:, i].std():.0f}"
                     for i in (0, 1) for x in (plain, warm)]  # returns, then lengths
            lines.append(f"| {env} | {os.path.basename(variant_dir)} | {len(runs)} | "
                         + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    with open(args.out, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
