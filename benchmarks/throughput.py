"""Training throughput of trpo_ou against the simulator floor and sb3-contrib's TRPO.

For each env it measures, each in a fresh process (so peak memory is per measurement):
  raw       random actions through the same env stack trpo_ou trains on (the floor);
  trpo      trpo_ou training, plain, evaluation off;
  trpo_ou   trpo_ou training with --ou (both parts of the strategy);
  trpo_cn1  trpo_ou training with --policy-noise-beta 1 (pink policy noise);
  overlap   trpo plus --overlap: the critic fit while a second process collects;
  workers2  trpo plus --workers 2 --overlap: two collecting processes;
  sb3       sb3-contrib TRPO with the same samples per update (if installed).
Repetitions are interleaved (raw, trpo, trpo_ou, sb3, raw, ...) so that drift in the
machine's speed hits all of them alike; the table shows medians and ratios.

    pip install -r benchmarks/requirements.txt
    python benchmarks/throughput.py                      # minutes
    python benchmarks/throughput.py --envs Walker2d-v5 --steps 20480 --repeats 3
    python benchmarks/throughput.py --kinds raw trpo overlap workers2 sb3
"""

import argparse
import json
import os
import platform
import resource
import signal
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def measure(kind, env_id, steps, batch):
    """Run one measurement in this process; returns steps/s and peak RSS in MiB."""
    import numpy as np
    import torch
    torch.set_num_threads(1)
    import trpo_ou
    if kind == "raw":
        env = trpo_ou.make_env(env_id)
        rng = np.random.default_rng(0)
        low, high = env.action_space.low, env.action_space.high
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(rng.uniform(low, high))
            if terminated or truncated:
                env.reset()
        elapsed = time.perf_counter() - t0
    elif kind in TRPO_KINDS:
        ou = kind == "trpo_ou"
        cfg = trpo_ou.Config(env=env_id, batch_steps=batch, total_steps=10 ** 9, eval_every=0,
                             ou_start=ou, ou_explore=ou, workers=2 if kind == "workers2" else 1,
                             policy_noise_beta=1.0 if kind == "trpo_cn1" else 0.0)
        trainer = trpo_ou.Trainer(cfg)
        t0 = time.perf_counter()
        with trpo_ou.collecting(trainer, kind in ("overlap", "workers2")):
            for _ in trainer.run():  # the training loop, to at least ``steps``
                if trainer.env_steps >= steps:
                    break
        elapsed, steps = time.perf_counter() - t0, trainer.env_steps
    elif kind == "sb3":
        from sb3_contrib import TRPO
        model = TRPO("MlpPolicy", env_id, n_steps=batch, device="cpu", seed=0)
        t0 = time.perf_counter()
        model.learn(total_timesteps=steps)
        elapsed = time.perf_counter() - t0
    peak = max(resource.getrusage(who).ru_maxrss for who in  # the largest process's
               (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024  # (with workers)
    return {"steps_per_s": steps / elapsed, "peak_mib": peak}


TRPO_KINDS = ("trpo", "trpo_ou", "trpo_cn1", "overlap", "workers2")
KINDS = ("raw", *TRPO_KINDS, "sb3")


def run_child(kind, env_id, steps, batch):
    out = subprocess.run([sys.executable, __file__, "--child", kind, env_id, str(steps), str(batch)],
                         capture_output=True, text=True, cwd=ROOT, check=False)
    if out.returncode != 0:  # its last line says why (a missing package, memory, ...)
        why = (out.stderr.strip().splitlines() or [f"exit status {out.returncode}"])[-1]
        sys.exit(f"throughput.py: error: {kind} on {env_id} failed: {why}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["Walker2d-v5", "Humanoid-v5"])
    p.add_argument("--steps", type=int, default=20_480, help="simulator steps per measurement")
    p.add_argument("--batch", type=int, default=2048, help="samples per update (both TRPOs)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS,
                   help="what to measure (default: all; sb3 needs sb3-contrib)")
    p.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    p.error = lambda message: sys.exit(f"throughput.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    for name in ("steps", "batch", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    import gymnasium as gym
    for env_id in args.envs:  # before the first measurement, not minutes into them
        try:
            gym.spec(env_id)
        except gym.error.Error as e:
            p.error(f"unknown env {env_id!r} ({e})")
    if args.child:
        kind, env_id, steps, batch = args.child
        print(json.dumps(measure(kind, env_id, int(steps), int(batch))))
        return
    kinds = list(dict.fromkeys(args.kinds))
    try:
        import sb3_contrib  # noqa: F401
    except ImportError:
        if "sb3" in kinds:
            print("sb3-contrib not installed (pip install -r benchmarks/requirements.txt): "
                  "skipped")
            kinds.remove("sb3")
    results = {(e, k): [] for e in args.envs for k in kinds}
    for r in range(args.repeats):
        for env_id in args.envs:
            for kind in kinds:
                m = run_child(kind, env_id, args.steps, args.batch)
                results[env_id, kind].append(m)
                print(f"  repeat {r}: {env_id:12s} {kind:8s} {m['steps_per_s']:7.0f} steps/s "
                      f"{m['peak_mib']:5.0f} MiB", flush=True)
    print(f"\n{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, {args.steps} steps x {args.repeats} repeats, medians\n")
    print("| env | measurement | steps/s | peak MiB | / raw | / sb3 |")
    print("|---|---|---:|---:|---:|---:|")
    for env_id in args.envs:
        med = {k: statistics.median(m["steps_per_s"] for m in results[env_id, k]) for k in kinds}
        for k in kinds:
            peak = max(m["peak_mib"] for m in results[env_id, k])
            vs_sb3 = f"{med[k] / med['sb3']:.2f}x" if "sb3" in med and k in TRPO_KINDS else ""
            vs_raw = f"{med[k] / med['raw']:.0%}" if "raw" in med else ""
            print(f"| {env_id} | {k} | {med[k]:.0f} | {peak:.0f} | {vs_raw} | {vs_sb3} |")
        for k in TRPO_KINDS[1:]:
            if k in med and "trpo" in med:
                print(f"| {env_id} | {k} / trpo | {med[k] / med['trpo']:.3f} | | | |")


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C
    try:
        main()
    except KeyboardInterrupt:  # Ctrl-C: it writes no file, and its child ends with it
        sys.exit("throughput.py: interrupted")
