"""Run the Figure 6-7 grid: {Walker2d-v5, Humanoid-v5} x {TRPO, TRPO + OU} x seeds 0-4.

Each run trains for 1M simulator steps into results/<env>/<variant>/seed<k>/ with the
default settings of trpo_ou.py. Two runs go side by side (one per core). The grid is
resumable: a finished run is skipped, a stopped one is continued with --resume, so the
command can simply be started again after an interruption.

    python experiments/reproduce.py                 # the whole grid
    python experiments/reproduce.py --envs Walker2d-v5 --seeds 0 1 --jobs 1
    python experiments/reproduce.py --envs Walker2d-v5 --variants trpo_ou_start trpo_ou_explore
"""

import argparse
import csv
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The paper's comparison, and the two halves of the strategy for the ablation.
VARIANTS = {"trpo": [], "trpo_ou": ["--ou"], "trpo_ou_start": ["--ou-start"],
            "trpo_ou_explore": ["--ou-explore"]}


def last_env_steps(run_dir):
    try:
        with open(os.path.join(run_dir, "progress.csv"), newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("env_steps", "").isdigit()]
        return int(rows[-1]["env_steps"]) if rows else 0
    except OSError:
        return 0


def run(env, variant, seed, total_steps):
    run_dir = os.path.join(ROOT, "results", env, variant, f"seed{seed}")
    if last_env_steps(run_dir) >= total_steps and os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
        return f"{run_dir}: done, skipped"
    if os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
        args = ["--resume", run_dir]
    else:
        args = ["--env", env, "--seed", str(seed), "--total-steps", str(total_steps),
                "--logdir", run_dir, "--overwrite", *VARIANTS[variant]]
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "stdout.log"), "a") as log:
        code = subprocess.call([sys.executable, os.path.join(ROOT, "trpo_ou.py"), *args, "--quiet"],
                               stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    if code == 0 and seed == 0:  # keep one small final policy per cell in git
        shutil.copy(os.path.join(run_dir, "checkpoint.pt"),
                    os.path.join(os.path.dirname(run_dir), "policy_seed0.pt"))
    return f"{run_dir}: exit {code}"


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["Walker2d-v5", "Humanoid-v5"])
    p.add_argument("--variants", nargs="+", default=["trpo", "trpo_ou"], choices=list(VARIANTS))
    p.add_argument("--seeds", nargs="+", type=int, default=list(range(5)))
    p.add_argument("--total-steps", type=int, default=1_000_000)
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args()
    # Seed-major order: every cell gets seed 0 before any gets seed 1, so a partial grid
    # is balanced.
    jobs = [(e, v, s) for s in args.seeds for e in args.envs for v in args.variants]
    with ThreadPoolExecutor(args.jobs) as pool:
        for message in pool.map(lambda j: run(*j, args.total_steps), jobs):
            print(message, flush=True)


if __name__ == "__main__":
    main()
