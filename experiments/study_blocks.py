"""The study's diagnostic docs blocks: the two draws of Humanoid-v5 TRPO and their marks, the
warm-up's share of steps, the seed counts, the pooled runs and the OU noise's std.
experiments/report.py --docs writes them (its docs_blocks)."""

import math

import numpy as np

from experiments import reproduce
from experiments.suite_blocks import progress_column, span
from experiments.tables import (
    flags_of_any,
    fmt_ci,
    fmt_diff,
    table,
)
from ou_noise import OUNoise
from plot import (
    LABELS,
    PAPER_FIGURES,
    final_train,
    label,
    ordered,
    pick,
    seeds_text,
)

DRAWS_SETTINGS = ["trpo_ou", "trpo_ou_start", "trpo_ou_explore", "start_p0.25", "start_p0.5",
                  "rho0.5", "both_start_p0.25_explore"]  # Humanoid-v5, seeds 0-4 each


MARKS = (300_000, 700_000, 1_000_000)


def draws_block(runs, reruns):
    """Humanoid-v5 TRPO drawn twice on seeds 0-4 (and 4 more seeds of the second draw),
    and each setting of seeds 0-4 against each draw (Welch, unadjusted)."""
    def finals(rs):
        return [r.final for r in rs]
    env = "Humanoid-v5"
    draws = [("committed runs, seeds 0-4 (the reference)",
              pick(runs, {(env, "trpo"): range(5)})),
             ("rerun by the current code, seeds 0-4", pick(reruns, {(env, "trpo"): range(5)})),
             ("rerun by the current code, seeds 0-8", pick(reruns, {(env, "trpo"): range(9)}))]
    lines = table(["TRPO draw", "final eval per seed", "mean [95% t-CI]", "median",
                   "final training return"],
                  [[name, ", ".join(f"{v:.0f}" for v in finals(rs)), fmt_ci(finals(rs)),
                    f"{np.median(finals(rs)):.0f}", fmt_ci([final_train(r) for r in rs])]
                   for name, rs in draws])
    rows = []
    for setting in DRAWS_SETTINGS:
        xs = finals(pick(runs, {(env, setting): range(5)}))
        rows.append([label(setting), fmt_ci(xs),
                     *(" p = ".join(fmt_diff(finals(rs), xs)) for _, rs in draws)])
    return lines + [""] + table(["setting (seeds 0-4)", "final eval", "minus the committed TRPO",
                                 "minus the rerun, seeds 0-4", "minus the rerun, seeds 0-8"],
                                rows)


def marks_block(runs, reruns):
    """Humanoid-v5: mean eval return at 300k / 700k / 1M steps (each run's evaluations within
    40k steps of the mark, then the mean over seeds), confirmation seeds 0-4."""
    def at(rs, mark):
        near = [r.eval_return[np.abs(r.eval_steps - mark) <= 40_000] for r in rs]
        means = [v.mean() for v in near if len(v)]
        return f"{np.mean(means):.0f}" if means else "no runs"
    env = "Humanoid-v5"
    groups = [("TRPO, committed (seeds 0-4)", pick(runs, {(env, "trpo"): range(5)})),
              ("TRPO, rerun (seeds 0-8)", pick(reruns, {(env, "trpo"): range(9)}))]
    groups += [(label(s), pick(runs, {(env, s): range(5)})) for s in DRAWS_SETTINGS[2:]]
    return table(["Humanoid-v5", *(f"{m // 1000}k" for m in MARKS)],
                 [[name, *(at(rs, m) for m in MARKS)] for name, rs in groups])


def warmup_block(runs, results):
    """Share of the simulator steps that were warm-up steps, over the run and over its first
    10 iterations (min-max over seeds), for every setting with part 1."""
    rows = []
    for env in ordered({r.env for r in runs}, PAPER_FIGURES):
        for setting in ordered({r.setting for r in runs if r.env == env}, LABELS):
            if not {"--ou", "--ou-start"} & set(flags_of_any(setting) or []):
                continue
            rs = [r for r in runs if r.env == env and r.setting == setting]
            shares = []
            for r in rs:
                warm, steps = (progress_column(results, r, c) for c in ("warmup_steps",
                                                                         "env_steps"))
                shares.append((warm[-1] / steps[-1], warm[9] / steps[9]))
            whole, first = np.array(shares).T * 100
            rows.append([env, label(setting), len(rs), span(whole, ".1f") + "%",
                         span(first, ".0f") + "%"])
    return table(["env", "setting", "seeds", "warm-up share of the steps",
                  "in the first 10 iterations"], rows)


def seeds_block(runs):
    """Walker2d-v5 seeds 0-9: final and best evaluation return of TRPO and TRPO + OU."""
    def of(setting, k):
        r = pick(runs, {("Walker2d-v5", setting): [k]})
        return [f"{r[0].final:.0f}", f"{r[0].eval_return.max():.0f}"] if r else ["", ""]
    return table(["seed", "TRPO final", "TRPO best", "TRPO + OU final", "TRPO + OU best"],
                 [[k, *of("trpo", k), *of("trpo_ou", k)] for k in range(10)])


def pooled_block(runs):
    """Walker2d-v5, every finished seed of start_p0.25 against every one of TRPO (not
    pre-declared). The replication's seeds join only once all its runs are in: before, the
    pooled estimate would show a piece of its result ahead of its one test."""
    env, rows = "Walker2d-v5", []
    replication = set(reproduce.group("replication"))
    finished = {(r.env, r.setting, r.seed) for r in runs if not r.in_progress}
    held = set() if replication <= finished else {k for _, _, k in replication}
    runs = [r for r in runs if r.env == env and r.seed not in held]
    base = [r.final for r in runs if r.setting == "trpo"]
    for setting in ("trpo", "start_p0.25"):
        rs = [r for r in runs if r.setting == setting]
        xs = [r.final for r in rs]
        diff = fmt_diff(base, xs) if setting != "trpo" else ("", "")
        rows.append([label(setting), seeds_text(r.seed for r in rs), fmt_ci(xs),
                     *diff])
    return table(["Walker2d-v5", "seeds", "final eval [95% t-CI]", "minus TRPO [Welch 95% CI]",
                  "p"], rows) + ([] if not held else [
        "", "(The replication's seeds join this table once all its runs are in.)"])


def ou_std_block(theta=0.15, sigma=0.2, dt=0.01):
    """Std of the OU noise (in action half-ranges) k steps after a start at x0 = 0: the
    exact transition's variance sigma^2 (1 - e^(-2 theta dt k)) / (2 theta)."""
    stationary = OUNoise(1, theta=theta, sigma=sigma, dt=dt).stationary_std
    rows = [[k, f"{stationary * math.sqrt(1 - math.exp(-2 * theta * dt * k)):.3f}"]
            for k in (1, 10, 100)]
    return table([f"steps after x0 = 0 (theta {theta}, sigma {sigma}, dt {dt})", "std"],
                 rows + [["stationary", f"{stationary:.3f}"]])
