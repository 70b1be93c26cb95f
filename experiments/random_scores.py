"""The score of a uniform-random policy on each task of the suite: the zero of the suite's
normalised scores.

The aggregate and the performance profile of the suite (plot.py) put every final score on
one scale, (score - random) / (peer - random): a random policy scores 0 and the peer's mean
1 (the min-max normalisation of Agarwal et al. 2021). Dividing by the peer's mean alone
would turn the order of a task with negative returns upside down (Reacher-v5: a return of
-10 against the peer's -5 would score 2).

For each env of experiments/reproduce.py's SUITE, this plays the project's evaluation
protocol with actions drawn uniformly from the action box: the env stack trpo_ou trains on,
plain resets from the evaluation seeds (1,000,000, 1,000,001, ...), and writes the mean
return to results/random_scores.json (and a table, results/random_scores.md):

    python experiments/random_scores.py                  # seconds
"""

import argparse
import json
import os
import signal
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = ROOT
import trpo_ou
from experiments.reproduce import SUITE

OUT = os.path.join(ROOT, "results", "random_scores.json")
EPISODES, ACTION_SEED = 100, 0
EVAL_SEED = trpo_ou.Config.eval_seed  # the first evaluation episode's env seed


def random_returns(env_id, episodes=EPISODES, seed=ACTION_SEED):
    """(returns, lengths) of ``episodes`` episodes of uniform-random actions, from plain
    resets with env seeds EVAL_SEED, EVAL_SEED + 1, ..."""
    env, rng = trpo_ou.make_env(env_id), np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    returns, lengths = [], []
    for i in range(episodes):
        env.reset(seed=EVAL_SEED + i)
        total, length, done = 0.0, 0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(rng.uniform(low, high))
            total, length, done = total + reward, length + 1, terminated or truncated
        returns.append(total)
        lengths.append(length)
    env.close()
    return np.array(returns), np.array(lengths)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.error = lambda message: sys.exit(f"random_scores.py: error: {message} (see --help)")
    p.parse_args(argv)
    scores, lines = {}, [
        (f"Uniform-random actions, {EPISODES} episodes per env from plain resets (env seeds "
        f"{EVAL_SEED:,} on; actions seeded {ACTION_SEED}). Written by "
        "experiments/random_scores.py; the zero of the suite's normalised scores."), "",
        "| env | mean return | std | episode length |", "|---|---:|---:|---:|"]
    for env_id in SUITE:
        returns, lengths = random_returns(env_id)
        scores[env_id] = float(returns.mean())
        lines.append(f"| {env_id} | {returns.mean():.1f} | {returns.std():.1f} | "
                     f"{lengths.mean():.0f} |")
        print(lines[-1], flush=True)
    record = {"episodes": EPISODES, "action_seed": ACTION_SEED, "eval_seed": EVAL_SEED,
              "scores": scores}
    try:
        trpo_ou.atomic_write(OUT, lambda f: f.write(json.dumps(record, indent=1) + "\n"))
        trpo_ou.atomic_write(OUT[:-len(".json")] + ".md",
                             lambda f: f.write("\n".join(lines) + "\n"))
    except OSError as e:
        sys.exit(f"random_scores.py: error: {e.strerror or e}: {e.filename}")
    print(f"wrote {os.path.relpath(OUT, ROOT)} and its .md")


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C
    try:
        main()
    except KeyboardInterrupt:  # Ctrl-C: what it writes is written whole or not at all
        sys.exit("random_scores.py: interrupted")
