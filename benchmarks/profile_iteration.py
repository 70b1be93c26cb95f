"""Where one training iteration of trpo_ou spends its time, phase by phase.

Wraps the phases of an iteration of ``Trainer.run`` with timers (env.step inside the rollout, the
rest of the rollout, GAE, the TRPO update, the critic fit) and prints milliseconds per
iteration, medians over a few iterations, and the share of each.

    python benchmarks/profile_iteration.py --env Humanoid-v5 --iterations 5
"""

import argparse
import os
import statistics
import sys
import time
from collections import defaultdict

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import trpo_ou


def timed(table, name, fn):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        table[name] += time.perf_counter() - t0
        return out
    return wrapper


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Walker2d-v5")
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--ou", action="store_true")
    p.error = lambda message: sys.exit(  # one line
        f"profile_iteration.py: error: {message} (see --help)")
    args = p.parse_args(argv)
    if args.iterations < 1:
        p.error(f"--iterations must be at least 1, got {args.iterations}")
    torch.set_num_threads(1)
    cfg = trpo_ou.Config(env=args.env, total_steps=10 ** 9, eval_every=0,
                         ou_start=args.ou, ou_explore=args.ou)
    try:
        trainer = trpo_ou.Trainer(cfg)
    except trpo_ou.UserError as e:
        p.error(str(e))
    iterations = trainer.run()  # the training loop, an iteration per next()
    next(iterations)  # warm up allocators and caches
    table = defaultdict(float)
    env = trainer.sampler.env
    env.step = timed(table, "env.step (rollout)", env.step)
    env.reset = timed(table, "env.reset (with any warm-up)", env.reset)
    trainer.sampler.collect = timed(table, "rollout total", trainer.sampler.collect)
    for name in ("compute_gae", "trpo_update", "fit_value"):
        setattr(trpo_ou, name, timed(table, name, getattr(trpo_ou, name)))
    rows = []
    for _ in range(args.iterations):
        table.clear()
        t0 = time.perf_counter()
        next(iterations)
        table["iteration total"] = time.perf_counter() - t0
        table["rollout overhead (policy, noise, normaliser, buffers)"] = (
            table["rollout total"] - table["env.step (rollout)"] - table["env.reset (with any warm-up)"])
        table["rest (normalising the batch, values, logging)"] = table["iteration total"] - (
            table["rollout total"] + table["compute_gae"] + table["trpo_update"] + table["fit_value"])
        rows.append(dict(table))
    total = statistics.median(r["iteration total"] for r in rows)
    print(f"{args.env}{' --ou' if args.ou else ''}: {cfg.batch_steps} agent steps per iteration, "
          f"median of {args.iterations}")
    for name in rows[0]:
        ms = statistics.median(r[name] for r in rows) * 1000
        print(f"  {name:55s} {ms:8.1f} ms  {ms / 10 / total:5.1f}%")


if __name__ == "__main__":
    main()
