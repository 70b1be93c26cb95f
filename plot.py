"""Figures and the results tables of TRPO with and without the OU sampling strategy.

Reads the runs that ``experiments/reproduce.py`` writes into
``results/<env>/<setting>/seed<k>/{progress.csv,config.json}`` and its groups of runs
(paper, ablation, screen, confirm, peer; the suite's suite-v1, suite-peer, defaults, suite
and suite-ou; replication), and writes into ``figures/``:

* ``fig6_walker2d.png``, ``fig7_humanoid.png``: Figures 6 and 7 of "Better Sampling Strategy
  for Locomotion Control Tasks", learning curves of TRPO and TRPO + OU (and of the peer
  sb3-contrib TRPO when present), evaluation return (left) and training return (right),
  mean over seeds with a 95% Student-t band; other envs go to ``curves_<env>.png``;
* ``ablation_<env>.png``: the same curves for each part of the strategy alone;
* ``sensitivity_<env>.png``: the screened settings, a dot per seed and the mean with its
  95% t-interval, final evaluation return and final training return;
* ``confirmation_<env>.png``: learning curves of the confirmation settings and TRPO, on the
  confirmation seeds (experiments/confirmation.json); ``confirmation_final_<env>.png``: their
  final returns, a dot per seed, as in the sensitivity figure;
* ``suite_curves.png``, ``suite_profile.png``: TRPO at v2 and v1 and the peer on the 9 MuJoCo
  tasks, a panel per task, and the performance profile of their final scores normalised
  between a random policy (0) and the peer (1);
* ``suite_ou_final.png``: the final eval per seed of the pre-declared suite comparisons
  (experiments/suite_ou.json), once all of them have finished;
* ``replication_Walker2d-v5.png``: the final eval per seed of the pre-declared replication
  (experiments/replication.json), once all its runs have finished;
* ``start_states.png``: speed and falls of the start states, from results/start_states.csv;
* ``fig2_gaussian_noise.png``, ``fig3_ou_noise.png``: Figures 2 and 3, a body pushed by white
  Gaussian noise barely moves, one pushed by OU noise of the same std travels far;
* ``results_table.md`` (also printed): per group, every setting found under results/, with
  the final evaluation return (mean, 95% t-interval, median, seeds above 1,000), the area
  under the evaluation curve, the final training return, and the difference from TRPO
  (Welch interval and p-value; Holm-adjusted for the confirmation's comparisons, and for
  the suite's 12 pre-declared ones in their own table).

Statistics are over seeds (3 to 30): Student-t intervals, Welch's t-test (both from
scipy.stats), Holm's correction; the suite's aggregate is an interquartile mean with a
stratified bootstrap (scipy.stats.bootstrap).
Figures or cells whose runs are missing are skipped with a one-line note.

With ``--docs`` it writes nothing of the above: it rewrites the tables of README.md and
docs/*.md (the blocks between ``<!-- BEGIN name -->`` and ``<!-- END name -->``) and
results/PROVENANCE.md from the finished runs, in a few seconds; the test suite fails when a
committed block differs from what it writes.

    python plot.py [--results results] [--figures figures] [--last 3]
    python plot.py --docs
"""

import argparse
import csv
import dataclasses
import json
import math
import os
import re
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import EngFormatter
from scipy import stats

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "experiments"))
import reproduce  # the settings and the groups of runs

from ou_noise import OUNoise

matplotlib.use("Agg")  # files only, no display needed (pyplot picks its backend lazily)

LABELS = {"trpo": "TRPO", "trpo_ou": "TRPO + OU", "trpo_ou_start": "TRPO + OU start states only",
          "trpo_ou_explore": "TRPO + OU exploration only",
          reproduce.PEER: "sb3-contrib TRPO (rl-zoo settings)", "gamma0.9999": "TRPO, gamma 0.9999"}
COLORS = {"trpo": "tab:blue", "trpo_ou": "tab:red", "trpo_ou_start": "tab:orange",
          "trpo_ou_explore": "tab:green", reproduce.PEER: "tab:gray", "trpo_v2": "tab:purple",
          "trpo_ou_v2": "tab:red", "start_p0.25_v2": "tab:olive", "gamma0.9999_v2": "tab:cyan"}
PAPER_FIGURES = {"Walker2d-v5": "fig6_walker2d.png", "Humanoid-v5": "fig7_humanoid.png"}
WALKS = 1000.0  # final eval return above this: the policy walks from a plain reset
GRID = 200
SAVE = {"dpi": 120, "metadata": {"Software": None}}  # no version stamp: reruns give equal files


def warn(message):
    print(f"note: {message}", file=sys.stderr)


class BadInput(reproduce.DamagedFile):
    """An input file that does not read as this script expects (one line, naming it)."""


def write_file(path, write, mode="w"):
    """``write(f)`` into ``path`` through trpo_ou.atomic_write: a crash or a full disk leaves
    the file as it was, and no temporary file."""
    import trpo_ou  # only here: it brings torch
    trpo_ou.atomic_write(path, write, mode)


def save(fig, path):
    try:
        write_file(path, lambda f: fig.savefig(f, format=Path(path).suffix[1:], **SAVE), "wb")
    finally:
        plt.close(fig)
    print(f"wrote {path}")


def label(setting):
    if setting.endswith(reproduce.V2):  # the same setting at the v2 defaults
        return f"{label(setting[:-len(reproduce.V2)])} (v2)"
    return LABELS.get(setting, setting)


# --------------------------------------------------------------------------- loading runs
@dataclass
class Run:
    env: str
    setting: str
    seed: int
    last_step: float         # env_steps of the last complete row
    in_progress: bool        # last_step below its budget (config.json) or the study's
    eval_steps: np.ndarray   # rows with an evaluation
    eval_return: np.ndarray
    train_steps: np.ndarray  # rows where a training episode finished
    train_return: np.ndarray

    @property
    def name(self):
        return f"{self.env}/{self.setting}/seed{self.seed}"


def read_rows(path):
    """(env_steps, train_return, eval_return) of each parsable row, NaN for empty cells or
    a missing column (the peer's progress.csv has fewer columns than ours)."""
    def num(row, col, name):
        text = row[col[name]].strip() if name in col else ""
        return float(text) if text else math.nan

    rows = []
    with open(path, newline="", errors="replace") as f:  # a damaged row is dropped below
        reader = csv.reader(f)
        header = next(reader, [])
        col = {name: i for i, name in enumerate(header)}
        for row in reader:
            if len(row) != len(header):  # a line cut short by a run still writing
                continue
            try:
                step = float(row[col["env_steps"]])
                values = (step, num(row, col, "train_return"), num(row, col, "eval_return"))
            except (ValueError, KeyError):
                continue
            if not rows or step > rows[-1][0]:  # keep env_steps strictly increasing
                rows.append(values)
    return np.array(rows, dtype=float).reshape(-1, 3)


def load_runs(results):
    """Every run under results/<env>/<setting>/seed<k>/ that has at least one evaluation."""
    runs, no_eval, short = [], [], []
    for path in sorted(Path(results).glob("*/*/seed*/progress.csv")):
        run_dir, name = path.parent, "/".join(path.parent.parts[-3:])
        try:
            seed = int(run_dir.name[len("seed"):])
            rows = read_rows(path)
        except (ValueError, OSError, UnicodeDecodeError) as e:
            warn(f"run {name}: cannot read it ({e}): skipped")
            continue
        has_eval, has_train = ~np.isnan(rows[:, 2]), ~np.isnan(rows[:, 1])
        if not has_eval.any():
            no_eval.append(name)
            continue
        total = None
        try:  # the budget tells a finished run from one still training
            total = json.loads((run_dir / "config.json").read_text())["total_steps"]
            if isinstance(total, bool) or not isinstance(total, (int, float)):
                raise TypeError(f"total_steps {total!r}")
        except (OSError, ValueError, KeyError, TypeError):
            total = None
            warn(f"run {name} has no readable config.json: finished once it reaches the "
                 f"study's {reproduce.TOTAL_STEPS:,} steps")
        if total is not None and total < reproduce.TOTAL_STEPS:  # a quick check, say
            short.append(name)
        # finished: at its budget and at the study's; a shorter run is no final score of it
        in_progress = bool(rows[-1, 0] < max(total or 0, reproduce.TOTAL_STEPS))
        runs.append(Run(run_dir.parts[-3], run_dir.parts[-2], seed, rows[-1, 0], in_progress,
                        rows[has_eval, 0], rows[has_eval, 2], rows[has_train, 0],
                        rows[has_train, 1]))
    if no_eval:
        warn(f"{len(no_eval)} runs have no evaluation yet, skipped: {', '.join(no_eval)}")
    if short:
        warn(f"{len(short)} runs have a budget below the study's {reproduce.TOTAL_STEPS:,} "
             f"steps, so they count as unfinished: {', '.join(short)}")
    running = [r.name for r in runs if r.in_progress]
    if running:
        warn(f"{len(running)} runs are in progress (their 'final' values are not final): "
             + ", ".join(running))
    return runs


def ordered(keys, first):
    """The keys in `first` first, in its order, then the others sorted."""
    return [k for k in first if k in keys] + sorted(set(keys) - set(first))


# --------------------------------------------------------------------------- statistics
def t_interval(values, axis=0):
    """Mean and its 95% Student-t interval, mean +- t_{0.975, n-1} s / sqrt(n), over axis."""
    values = np.asarray(values, dtype=float)
    n, mean = values.shape[axis], values.mean(axis=axis)
    if n < 2:
        return mean, mean * math.nan, mean * math.nan
    half = stats.t.ppf(0.975, n - 1) * values.std(axis=axis, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def welch(a, b):
    """mean(b) - mean(a), its 95% Welch-Satterthwaite t-interval and the two-sided p-value of
    Welch's t-test (scipy.stats.ttest_ind, equal_var=False); NaN where undefined (fewer than
    2 seeds, or no spread at all)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    diff = b.mean() - a.mean() if len(a) and len(b) else math.nan  # no warning on none
    if len(a) < 2 or len(b) < 2 or a.var() + b.var() == 0:
        return diff, math.nan, math.nan, math.nan
    test = stats.ttest_ind(b, a, equal_var=False)
    low, high = test.confidence_interval(0.95)
    return diff, float(low), float(high), float(test.pvalue)


def holm(p_values, family=None):
    """Holm's step-down adjustment of a family of p-values. NaN ones (tests not run) get no
    adjusted value; ``family``, the size of the family planned (default: the tests run),
    counts them as if their p were 1, which keeps the adjustment valid while some are
    missing."""
    p = np.asarray(p_values, dtype=float)
    adjusted, tested = np.full(len(p), math.nan), np.flatnonzero(~np.isnan(p))
    m, running = max(len(tested), family or 0), 0.0
    for rank, i in enumerate(tested[np.argsort(p[tested], kind="stable")]):
        running = max(running, min(1.0, (m - rank) * p[i]))  # monotone in the sorted order
        adjusted[i] = running
    return adjusted


# --------------------------------------------------------------------------- per-run outcomes
def final_eval(run, last):
    """Mean of the run's last `last` evaluations (deterministic policy, plain resets)."""
    return run.eval_return[-last:].mean()


def final_train(run, last_train=10):
    """Mean training return of the last `last_train` rows that have one; NaN if none."""
    return run.train_return[-last_train:].mean() if len(run.train_return) else math.nan


def mean_eval_return(run):
    """Area under the eval curve over its steps span: the mean return over the run."""
    span = run.eval_steps[-1] - run.eval_steps[0]
    if span <= 0:
        return run.eval_return[0]
    return np.trapezoid(run.eval_return, run.eval_steps) / span


# --------------------------------------------------------------------------- learning curves
def smooth(steps, values, window=5):
    """Trailing moving average over `window` iterations: training returns are noisy."""
    if not len(values):  # e.g. the peer, whose progress.csv may hold no training return
        return steps, values
    window = max(1, min(window, len(values)))
    kernel = np.ones(window) / window
    return steps[window - 1:], np.convolve(values, kernel, mode="valid")


def band(curves):
    """Interpolate each run's (steps, values) onto a common grid; mean and 95% t-band.

    Evaluation points of different runs fall at different env_steps (warm-up steps shift
    them), so averaging needs a grid; it spans only the steps every run covers, so a
    shorter run cannot bend the tail of the mean. The grid is the runs' own steps (no
    peak is shaved off between grid points) unless they are more than GRID."""
    lo, hi = max(s[0] for s, _ in curves), min(s[-1] for s, _ in curves)
    grid = np.unique(np.concatenate([s for s, _ in curves]))
    grid = grid[(grid >= lo) & (grid <= hi)]
    if len(grid) > GRID:
        grid = np.linspace(lo, hi, GRID)
    elif len(grid) == 0:  # the runs do not overlap at all (each has barely started)
        grid = np.array([hi])
    return (grid, *t_interval([np.interp(grid, s, v) for s, v in curves]))


def plot_curves(env, runs, path, title):
    settings = ordered({r.setting for r in runs}, LABELS)
    longest = max(r.last_step for r in runs)
    short = [r.name for r in runs if r.last_step < 0.99 * longest]
    if short:
        warn(f"{path.name}: runs shorter than the others, curves cut at the shortest: "
             + ", ".join(short))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), sharex=True)
    panels = [("evaluation return (mean action, plain resets)",
               lambda r: (r.eval_steps, r.eval_return)),
              ("training return (smoothed, 5 iterations)",
               lambda r: smooth(r.train_steps, r.train_return))]
    others = iter(plt.get_cmap("tab10").colors[4:] * 4)  # colours for settings not in COLORS
    colors = {s: COLORS.get(s) or next(others) for s in settings}
    for ax, (panel, curve_of) in zip(axes, panels):
        for s in settings:
            curves = [curve_of(r) for r in runs if r.setting == s]
            curves = [c for c in curves if len(c[0])]  # e.g. no training return logged
            if not curves:
                ax.plot([], [], color=colors[s], label=f"{label(s)}: not logged")
                continue
            grid, mean, low, high = band(curves)
            ax.plot(grid, mean, color=colors[s], label=f"{label(s)} (n={len(curves)})",
                    marker="o" if len(grid) == 1 else None)
            ax.fill_between(grid, low, high, color=colors[s], alpha=0.25, linewidth=0)
        ax.set(title=panel, xlabel="simulator steps (agent + warm-up)", ylabel="return")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", fontsize="small")
    fig.suptitle(f"{title}\nmean over seeds (n in the legends), 95% Student-t band")
    fig.tight_layout()
    save(fig, path)


def plot_suite(runs, figures, last):
    """The suite's figures: learning curves, one panel per env (ours at v2 and v1, and the
    peer), and the performance profile of peer-normalised final scores (Agarwal et al.)."""
    cells = suite_cells()
    fig, axes = plt.subplots(3, 3, figsize=(14, 11))
    for ax, env in zip(axes.flat, reproduce.SUITE):
        for s, name in SUITE_SIDES:
            rs = pick(runs, {(env, s): cells.get((env, s), [])})
            if rs:  # min-max over seeds: a t-band of 2 or 3 seeds would fill the panel
                grid, mean, _, _ = band([(r.eval_steps, r.eval_return) for r in rs])
                each = [np.interp(grid, r.eval_steps, r.eval_return) for r in rs]
                ax.plot(grid, mean, color=COLORS.get(s), label=f"{name} (n={len(rs)})")
                ax.fill_between(grid, np.min(each, 0), np.max(each, 0), color=COLORS.get(s),
                                alpha=0.25, linewidth=0)
        if not ax.lines:
            ax.text(0.5, 0.5, "not run yet", ha="center", va="center", transform=ax.transAxes)
        ax.set(title=env, xlabel="simulator steps", ylabel="eval return")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", fontsize="small")
    fig.suptitle("TRPO on the MuJoCo suite: mean eval return over seeds, shaded from the "
                 "lowest to the highest seed")
    fig.tight_layout()
    save(fig, figures / "suite_curves.png")
    scores = {s: normalised_scores(runs, [s], last)[s] for s, _ in SUITE_SIDES[:2]}
    if not any(scores.values()):
        warn("no env has finished runs of ours and the peer: suite_profile.png not drawn")
        return
    pooled = {s: np.concatenate(list(v.values())) for s, v in scores.items() if v}
    taus = np.linspace(0, max(2.0, *(v.max() for v in pooled.values())), 201)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for (s, name), v in ((side, pooled[side[0]]) for side in SUITE_SIDES if side[0] in pooled):
        ax.plot(taus, [(v > t).mean() for t in taus], color=COLORS[s],
                label=f"{name}, {len(v)} runs on {len(scores[s])} envs")
    ax.set(xlabel="normalised final eval, 0 random, 1 the peer's mean on the env (tau)",
           ylabel="fraction of runs with a score > tau",
           title="Performance profile (Agarwal et al. 2021)")
    ax.axvline(1.0, color="0.5", linewidth=0.8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    save(fig, figures / "suite_profile.png")


def plot_suite_ou(runs, path, decl_path=None):
    """The declared comparisons' final eval per seed, once all have finished: a panel per
    env, TRPO, --ou and the repair at v2 side by side, a dot per seed (a line joins a seed's
    three) and the mean with its 95% t-interval."""
    decl, finals, tests = suite_ou_tests(runs, decl_path)
    if tests is None:  # as the table: nothing shown before every declared run is in
        warn(f"not every run of experiments/suite_ou.json has finished: {path.name} not drawn")
        return
    sides = [decl["baseline"], *decl["settings"]]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), squeeze=False)
    finished = [r for r in runs if not r.in_progress]
    for ax, env in zip(axes.flat, decl["envs"]):
        by_seed = {}
        for x, side in enumerate(sides):
            for r in pick(finished, {(env, side + reproduce.V2): decl["seeds"]}):
                by_seed.setdefault(r.seed, {})[x] = final_eval(r, decl["last_evals"])
            v = finals[env, side]
            if v:
                mean, low, high = t_interval(v)
                err = None if math.isnan(low) else [[mean - low], [high - mean]]
                ax.errorbar(x + 0.18, mean, yerr=err, fmt="D", ms=5, capsize=3, zorder=4,
                            color=COLORS[side + reproduce.V2])
        for points in by_seed.values():
            xs = sorted(points)
            ax.plot(xs, [points[x] for x in xs], color="0.6", linewidth=0.7, marker="o", ms=4,
                    zorder=3)
        ax.set_xticks(range(len(sides)), [f"{label(s)}\n(n={len(finals[env, s])})"
                                          for s in sides], fontsize="small")
        ax.set(title=env, ylabel="final eval return")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("The OU strategy at the v2 defaults: final eval return per seed (a line per "
                 "seed), mean and 95% t-interval")
    fig.tight_layout()
    save(fig, path)


def plot_replication(runs, path, decl_path=None):
    """The pre-declared replication's final eval per seed, once all its runs are in (as its
    table: nothing shown before)."""
    decl, sides, finished, complete = replication_runs(runs, decl_path)
    if not complete:
        warn(f"not every run of experiments/replication.json has finished: {path.name} not "
             "drawn")
        return
    plot_strips(finished[sides[0]] + finished[sides[1]], path, decl["last_evals"], [("baseline", [sides[0]]),
                                                 ("declared setting", [sides[1]])],
                f"{decl['env']}: the pre-declared replication, seeds "
                f"{reproduce.seeds_text(decl['seeds'])}")


# --------------------------------------------------------------------------- Figures 2 and 3
def push_body(force, dt=0.01, friction=0.1):
    """Position of a point mass pushed by force[t] (rows: steps, columns: sample paths)."""
    v, x, positions = np.zeros(force.shape[1]), np.zeros(force.shape[1]), []
    for f in force:
        v = v + (f - friction * v) * dt
        x = x + v * dt
        positions.append(x)
    return np.array(positions)


def plot_noise_figures(figures, steps=1000, paths=5, theta=0.15, dt=0.01):
    white = np.random.default_rng(2).standard_normal((steps, paths))
    # sigma / sqrt(2 theta) = 1: the OU noise has the white noise's std, only its memory differs.
    ou = OUNoise(paths, theta=theta, sigma=math.sqrt(2 * theta), dt=dt, rng=3)
    # Start in the stationary law (not at 0) so the std is 1 at every step, as for white noise.
    ou.x = np.random.default_rng(4).standard_normal(paths) * ou.stationary_std
    colored = np.array([ou.sample() for _ in range(steps)])
    signals = {"fig2_gaussian_noise.png": ("Figure 2: white Gaussian noise N(0, 1)", white),
               "fig3_ou_noise.png": (f"Figure 3: OU noise, same std (theta={theta}, dt={dt})",
                                     colored)}
    positions = {name: push_body(force, dt) for name, (_, force) in signals.items()}
    # Same limits in both figures, so the two can be compared at a glance.
    force_lim = max(np.abs(f).max() for _, f in signals.values()) * 1.05
    pos_lim = max(np.abs(p).max() for p in positions.values()) * 1.05
    for name, (title, force) in signals.items():
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
        top.plot(force, linewidth=0.6)
        top.set(title=title, ylabel="noise (force)", ylim=(-force_lim, force_lim))
        bottom.plot(positions[name], linewidth=1.2)
        bottom.text(0.02, 0.92, f"largest |position|: {np.abs(positions[name]).max():.1f}",
                    transform=bottom.transAxes)
        bottom.set(xlabel="time step", ylabel="position of the body", ylim=(-pos_lim, pos_lim))
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
        fig.tight_layout()
        save(fig, Path(figures) / name)


# --------------------------------------------------------------------------- groups of runs
def cells_of(triples):
    """(env, setting) -> seeds, in the group's order, from reproduce's (env, setting, seed)."""
    cells = {}
    for env, setting, seed in triples:
        cells.setdefault((env, setting), []).append(seed)
    return cells


def sections():
    """(key, title, cells, reference cells) of each group, as the table and figures use them.

    References are cells of another group shown beside a group's own (TRPO for the p-values,
    each part alone for the screen), on the envs the group covers."""
    paper = cells_of(reproduce.paper())
    trpo = {cell: seeds for cell, seeds in paper.items() if cell[1] == "trpo"}
    ablation = cells_of(reproduce.ablation())
    screen = cells_of(reproduce.screen())
    return [("paper", "Paper comparison (Figures 6-7): TRPO with and without the OU strategy",
             paper, {}),
            ("ablation", "Ablation: each part of the OU strategy alone", ablation, trpo),
            ("screen", "Screening: one change at a time, 3 seeds", screen, {**trpo, **ablation}),
            ("confirm", "Confirmation: the settings chosen after screening, on fresh seeds",
             cells_of(reproduce.confirm()), {}),
            ("peer", "Peer implementation: sb3-contrib TRPO", cells_of(reproduce.peer()), trpo),
            ("suite", "The other MuJoCo tasks at the v1 defaults: TRPO and the peer",
             cells_of(reproduce.suite_v1() + reproduce.suite_peer()), {}),
            ("defaults", "Screening of candidate defaults (experiments/defaults.json), 3 seeds",
             cells_of(reproduce.defaults()),
             {(env, "trpo"): range(3) for env, _, _ in reproduce.defaults()}),
            ("replication", "Replication (pre-declared, experiments/replication.json)",
             cells_of(reproduce.replication()), {}),
            ("suite-v2", "TRPO at the v2 defaults on the MuJoCo suite",
             cells_of(reproduce.suite()), {}),
            ("suite-ou", ("The OU strategy at the v2 defaults (pre-declared, "
             "experiments/suite_ou.json)"), cells_of(reproduce.suite_ou()), {}),
            ("swimmer-gamma", "Swimmer-v5 at the peer's gamma 0.9999 (a diagnostic)",
             cells_of(reproduce.swimmer_gamma()), {})]


def pick(runs, cells):
    """The runs that belong to the cells, in the cells' order."""
    return [r for (env, s), seeds in cells.items() for r in runs
            if r.env == env and r.setting == s and r.seed in seeds]


# --------------------------------------------------------------------------- tables
def fmt_ci(values):
    if len(values) == 0:
        return "no runs"
    mean, low, high = t_interval(values)
    return f"{mean:.0f}" if math.isnan(low) else f"{mean:.0f} [{low:.0f}, {high:.0f}]"


def fmt_p(p):
    return "n/a" if math.isnan(p) else "< 0.001" if p < 0.001 else f"{p:.3f}"


def fmt_diff(a, b):
    diff, low, high, p = welch(a, b)
    interval = "" if math.isnan(low) else f" [{low:+.0f}, {high:+.0f}]"
    return f"{diff:+.0f}{interval}", fmt_p(p)


def flags_of_any(setting):
    """The setting's flags, None for one this checkout does not know."""
    try:
        return reproduce.flags_of(setting)
    except (KeyError, ValueError):
        return None


def flags_text(setting):
    if setting == reproduce.PEER:
        return "benchmarks/sb3_trpo.py"
    flags = flags_of_any(setting)
    return "?" if flags is None else f"`{' '.join(flags)}`" if flags else ""


def table_rows(runs, cells, refs, last):
    """One markdown row per (env, setting) with runs; the (env, setting)s without any."""
    envs = ordered({env for env, _ in cells}, PAPER_FIGURES)
    lines, missing = [], []
    for env in envs:
        env_cells = {**{c: k for c, k in refs.items() if c[0] == env},
                     **{c: k for c, k in cells.items() if c[0] == env}}
        group = {c: pick(runs, {c: k}) for c, k in env_cells.items()}
        base = [final_eval(r, last) for r in group.get((env, "trpo"), []) if not r.in_progress]
        for (_, setting), seeds in env_cells.items():
            rs = group[(env, setting)]
            if not rs:
                missing.append(f"{env}/{setting}")
                continue
            final = np.array([final_eval(r, last) for r in rs])
            train = np.array([final_train(r) for r in rs])
            train = train[~np.isnan(train)]
            running = sum(r.in_progress for r in rs)
            n = f"{len(rs)}" + (f" of {len(seeds)}" if len(rs) < len(seeds) else "")
            n += f" ({running} in progress)" if running else ""
            done = [v for v, r in zip(final, rs) if not r.in_progress]  # tests: finished runs
            diff, p = fmt_diff(base, done) if base and done and setting != "trpo" else ("", "")
            ref = " *" if (env, setting) in refs and (env, setting) not in cells else ""
            lines.append(
                f"| {env} | {label(setting)}{ref} | {flags_text(setting)} | {n} | "
                f"{fmt_ci(final)} | {np.median(final):.0f} | {(final > WALKS).sum()}/{len(rs)} | "
                f"{fmt_ci([mean_eval_return(r) for r in rs])} | "
                f"{fmt_ci(train) if len(train) else 'n/a'} | {diff} | {p} |")
    return lines, missing


HEADER = [("| env | setting | flags | seeds | final eval return: mean [95% t-CI] | median "
           "| seeds > 1000 | mean eval return (AUC) | final training return | final eval "
           "- TRPO [Welch 95% CI] | p (Welch) |"), "|---|---|---|---|---|---|---|---|---|---|---|"]


def confirmation_results(runs, conf, last):
    """(planned comparisons, tests, Holm p-values, complete) of the confirmation file: a test
    (env, a, b, seeds of a, seeds of b, a - b, low, high, p) per comparison with finished
    runs on both sides, Welch's, then Holm over the whole planned family; complete once every
    planned comparison is tested on all of its runs (the confirmation's answer)."""
    cells = cells_of(reproduce.confirm())
    finished = [r for r in runs if not r.in_progress]  # a test is on finished runs only
    planned = [(env, a, b) for env in conf["envs"] for a, b in conf.get("comparisons", [])]
    tests = []
    for env, a, b in planned:
        xa = [final_eval(r, last) for r in pick(finished, {(env, a): cells[(env, a)]})]
        xb = [final_eval(r, last) for r in pick(finished, {(env, b): cells[(env, b)]})]
        if xa and xb:
            tests.append((env, a, b, len(xa), len(xb), *welch(xb, xa)))
    complete = len(tests) == len(planned) and all(
        na == len(cells[env, a]) and nb == len(cells[env, b]) and not math.isnan(p)
        for env, a, b, na, nb, *_, p in tests)
    return planned, tests, holm([t[-1] for t in tests], family=len(planned)), complete


def confirmation_tests(runs, conf, last):
    """Each comparison of the confirmation file on each env: Welch, then Holm over them all."""
    cells = cells_of(reproduce.confirm())
    planned, tests, adjusted, complete = confirmation_results(runs, conf, last)
    if not tests:
        return [f"No confirmation comparison has finished runs yet (of {len(planned)})."]
    lines = [("| env | comparison | finished seeds | final eval difference [Welch 95% CI] "
              "| p (Welch) | p (Holm) |"), "|---|---|---|---|---|---|"]
    for (env, a, b, na, nb, diff, low, high, p), p_holm in zip(tests, adjusted):
        size_a, size_b = len(cells[(env, a)]), len(cells[(env, b)])
        interval = "" if math.isnan(low) else f" [{low:+.0f}, {high:+.0f}]"
        lines.append(f"| {env} | {label(a)} - {label(b)} | {na} of {size_a} vs {nb} of {size_b} "
                     f"| {diff:+.0f}{interval} | {fmt_p(p)} | {fmt_p(p_holm)} |")
    run = int((~np.isnan([t[-1] for t in tests])).sum())
    all_tested = run == len(planned)
    tested = ("all are tested" if all_tested else f"{run} can be tested so far, "
              "and the others count as p = 1 until they can")
    lines += ["", (f"Holm's step-down correction over the {len(planned)} pre-declared "
                   "comparisons of experiments/confirmation.json (every comparison on every "
                   f"env); {tested}.")]
    if not complete:
        lines += ["", ("**Interim**: not every confirmation run has finished; these p-values "
                       "are not the confirmation's answer.")]
    return lines


def section_lines(runs, key, cells, refs, last):
    """The markdown of one group's section of the results table (without its heading)."""
    if key == "confirm" and reproduce.load_confirmation() is None:
        return ["experiments/confirmation.json is missing: no confirmation yet."]
    if key == "replication":  # no estimate before all its runs are in: its own block
        return replication_block(runs)
    if key == "suite-ou":  # the same: the declared tests, once all are in
        return suite_ou_block(runs)
    lines, missing = table_rows(runs, cells, refs, last)
    if missing:
        warn(f"{key}: no runs yet for {', '.join(missing)}")
    if not pick(runs, cells):  # only reference rows: nothing of the group to show
        return [f"No runs yet (of {sum(map(len, cells.values()))})."]
    out = HEADER + lines
    if any(c not in cells for c in refs):
        out += ["", "\\* reference rows, from the runs of another group."]
    if key == "confirm":
        out += ["", *confirmation_tests(runs, reproduce.load_confirmation(), last)]
    return out


def results_tables(runs, last):
    out = []
    claimed = set()
    for key, title, cells, refs in sections():
        claimed |= {(env, s, k) for (env, s), seeds in cells.items() for k in seeds}
        out += ["", f"## {title}", "", *section_lines(runs, key, cells, refs, last)]
    other = [r for r in runs if (r.env, r.setting, r.seed) not in claimed]
    if other:
        cells = cells_of(sorted((r.env, r.setting, r.seed) for r in other))
        out += ["", "## Other runs (in no group of experiments/reproduce.py)", "", *HEADER,
                *table_rows(other, cells, {}, last)[0]]
    note = (f"Final eval return: mean of each run's last {last} evaluations (deterministic "
            "policy, plain resets), then mean over seeds [95% Student-t interval], median, "
            f"and how many seeds end above {WALKS:.0f} (on Walker2d-v5: learned to walk). "
            "AUC: the area under the evaluation curve over its span. Final training return: "
            "mean of the last 10 iterations' training return, with the setting's own start "
            "states and noise. Difference and p: Welch's t-test against TRPO's row of the "
            "same env, on finished runs only, unadjusted except where marked Holm.")
    return "\n".join(["# Results", "", note, *out])


# --------------------------------------------------------------------------- strip plots
SCREEN_PARTS = [("references", ["trpo", "trpo_ou_start", "trpo_ou_explore"]),
                ("start states (part 1)", [s for s in reproduce.SCREEN if s.startswith("start_")]),
                ("exploration (part 2)", [s for s in reproduce.SCREEN if s.startswith("explore_")]),
                ("policy noise rho", [s for s in reproduce.SCREEN if s.startswith("rho")])]


def plot_strips(runs, path, last, parts, title):
    """A dot per seed and the mean with its t-interval, per setting, grouped in parts
    [(part name, [setting, ...]), ...]; settings without runs are left out."""
    by_setting = {}
    for r in runs:
        by_setting.setdefault(r.setting, []).append(r)
    part_color = dict(zip([p for p, _ in parts], ["black", "tab:orange", "tab:green",
                                                   "tab:purple"]))  # the same with runs missing
    parts = [(part, [s for s in names if s in by_setting]) for part, names in parts]
    parts = [(part, names) for part, names in parts if names]
    settings = [s for _, names in parts for s in names]
    fig, axes = plt.subplots(2, 1, figsize=(max(7.0, 0.7 * len(settings) + 2), 8.5), sharex=True)
    metrics = [(f"final evaluation return\n(last {last} evals, plain resets)",
                lambda r: final_eval(r, last)),
               ("final training return\n(last 10 iterations)", final_train)]
    cut = False
    for ax, (ylabel, metric) in zip(axes, metrics):
        x, shown, reach = 0, [], []
        for part, names in parts:
            for s in names:
                v = np.array([metric(r) for r in by_setting[s]])
                v = v[~np.isnan(v)]
                if len(v):
                    jitter = np.linspace(-0.15, 0.15, len(v)) if len(v) > 1 else np.zeros(1)
                    ax.scatter(x - 0.1 + jitter, v, s=16, alpha=0.6, color=part_color[part],
                               zorder=3, linewidths=0)
                    mean, low, high = t_interval(v)
                    err = None if math.isnan(low) else [[mean - low], [high - mean]]
                    ax.errorbar(x + 0.22, mean, yerr=err, fmt="D", ms=5, capsize=3,
                                color=part_color[part], zorder=4)
                    shown += list(v)
                    reach += [low, high]
                x += 1
            if x < len(settings):
                ax.axvline(x - 0.5, color="gray", linewidth=0.5)
        trpo = [metric(r) for r in by_setting.get("trpo", [])]
        if trpo and not np.isnan(trpo).all():
            ax.axhline(np.nanmean(trpo), color="tab:blue", linestyle="--", linewidth=1,
                       label="TRPO mean")
        if shown:  # the axes fit the seeds: an interval of 2 or 3 seeds may run past them
            pad = 0.08 * (max(shown) - min(shown)) or 1.0
            ax.set_ylim(min(shown) - pad, max(shown) + pad)
            cut |= any(v < min(shown) - pad or v > max(shown) + pad for v in reach)
        ax.set_ylabel(ylabel)
        ax.grid(axis="y", alpha=0.3)
    axes[0].axhline(WALKS, color="gray", linestyle=":", linewidth=1, label=f"{WALKS:.0f}")
    axes[0].legend(loc="best", fontsize="small", framealpha=0.9)
    x = 0
    for part, names in parts:  # part names above the top panel
        axes[0].text(x - 0.4, 1.02, part, transform=axes[0].get_xaxis_transform(),
                     fontsize="small", color=part_color[part])
        x += len(names)
    def n_of(s):
        running = sum(r.in_progress for r in by_setting[s])
        return f"n={len(by_setting[s])}" + (f", {running} running" if running else "")
    labels = [f"{label(s)} ({n_of(s)})" for s in settings]
    axes[1].set_xticks(range(len(settings)), labels, rotation=40, ha="right", fontsize="small")
    fig.suptitle(f"{title}\ndots: seeds; diamonds: mean with 95% Student-t interval"
                 + (" (cut at the axes)" if cut else ""))
    fig.tight_layout()
    save(fig, path)


START_COLUMNS = ("velocity_norm_median", "velocity_norm_q10", "velocity_norm_q90",
                 "fall_fraction")


def read_start_states(csv_path):
    """The rows of experiments/start_state_check.py --start-states' .csv, each checked; a
    damaged file is a BadInput (before any figure is written)."""
    try:
        with open(csv_path, newline="") as f:
            rows = list(csv.DictReader(f))
        for r in rows:
            r["env"], r["setting"], r["starts"], [float(r[c]) for c in START_COLUMNS]
    except (ValueError, TypeError, KeyError) as e:  # a short row reads None
        raise BadInput(f"{csv_path} is damaged ({type(e).__name__}: {e}); make it again with "
                       "python experiments/start_state_check.py --start-states") from None
    if not rows:
        raise BadInput(f"{csv_path} has no rows; make it again with python "
                       "experiments/start_state_check.py --start-states")
    return rows


def plot_start_states(rows, path):
    """Speed of the start states (median, q10-q90, log scale) and the fall fraction."""
    envs = ordered({r["env"] for r in rows}, PAPER_FIGURES)
    fig, axes = plt.subplots(len(envs), 2, figsize=(11, 0.45 * len(rows) + 1.8 * len(envs)),
                             squeeze=False, gridspec_kw={"width_ratios": [2, 1]})
    for (speed_ax, fall_ax), env in zip(axes, envs):
        env_rows = [r for r in rows if r["env"] == env]
        y = np.arange(len(env_rows))
        med, q10, q90 = (np.array([float(r[f"velocity_norm_{c}"]) for r in env_rows])
                         for c in ("median", "q10", "q90"))
        speed_ax.errorbar(med, y, xerr=[med - q10, q90 - med], fmt="o", capsize=3)
        speed_ax.set(xscale="log", title=f"{env}: speed of the start states (median, q10-q90)",
                     xlabel="velocity norm (log scale)")
        fall_ax.barh(y, [float(r["fall_fraction"]) for r in env_rows], color="tab:red")
        fall_ax.set(title="warm-ups that fell", xlabel="fraction", xlim=(0, 1))
        for ax in (speed_ax, fall_ax):
            ax.set_yticks(y, [f"{label(r['setting'])} ({r['starts']} starts)" for r in env_rows]
                          if ax is speed_ax else [])
            ax.invert_yaxis()
            ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    save(fig, path)


# --------------------------------------------------------------------------- docs blocks
# The tables of README.md and docs/*.md are blocks between "<!-- BEGIN name -->" and
# "<!-- END name -->", written here from the committed results (finished runs only, so a
# tree with live runs and a clean clone agree), so no number in them is typed by hand.
BLOCK = re.compile(r"(<!-- BEGIN (\S+) -->\n)(.*?)(<!-- END \2 -->)", re.DOTALL)
DOC_FILES = ["README.md", "docs/*.md"]
DRAWS_SETTINGS = ["trpo_ou", "trpo_ou_start", "trpo_ou_explore", "start_p0.25", "start_p0.5",
                  "rho0.5", "both_start_p0.25_explore"]  # Humanoid-v5, seeds 0-4 each
MARKS = (300_000, 700_000, 1_000_000)
# Tianshou's TRPO benchmark at 1M steps (v3 envs, Walker2d and Humanoid included): max over
# training of the mean eval curve over 10 seeds, +- its std over seeds, as published.
TIANSHOU = {"Walker2d-v5": "3826.7 +- 782.7", "Humanoid-v5": "810.1 +- 126.1",
            "Hopper-v5": "2046.0 +- 1037.9", "HalfCheetah-v5": "4471.2 +- 804.9",
            "Ant-v5": "2866.7 +- 707.9", "Swimmer-v5": "40.9 +- 19.6",
            "InvertedPendulum-v5": "1000.0 +- 0.0", "InvertedDoublePendulum-v5": "8435.2 +- 1073.3",
            "Reacher-v5": "-5.1 +- 0.8"}
# OpenAI Baselines' TRPO (trpo_mpi) at 1M steps, read by eye off the MuJoCo learning curves
# of its published benchmark page (the final value of the mean curve, v1/v2 envs) as issue
# 18 gives them: approximate, and none for Ant and Humanoid.
BASELINES = {"HalfCheetah-v5": "~1350", "Hopper-v5": "~2200", "Walker2d-v5": "~2350",
             "Swimmer-v5": "~95", "Reacher-v5": "~-5", "InvertedPendulum-v5": "~910",
             "InvertedDoublePendulum-v5": "~7000"}


def table(header, rows):
    """A markdown table: header cells, then one list of cells per row."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(str(c) for c in row) + " |" for row in rows)]


def progress_column(results, run, name):
    """One column of a run's progress.csv as floats (NaN where empty)."""
    path = Path(results) / run.env / run.setting / f"seed{run.seed}" / "progress.csv"
    def value(text):
        try:
            return float(text)
        except ValueError:  # empty, or a damaged cell
            return math.nan
    with open(path, newline="", errors="replace") as f:
        return np.array([value(row[name]) for row in csv.DictReader(f)
                         if row.get(name) is not None])


def finals_text(rs, last):
    """Final eval: 'mean [95% t-CI]', median and n of the runs, or 'not run yet'."""
    if not rs:
        return ["not run yet", "", "0"]
    final = [final_eval(r, last) for r in rs]
    return [fmt_ci(final), f"{np.median(final):.0f}", str(len(rs))]


def best_mean_eval(rs):
    """Tianshou's metric: the maximum over training of the seed-mean evaluation curve."""
    if not rs:
        return ""
    _, mean, _, _ = band([(r.eval_steps, r.eval_return) for r in rs])
    return f"{mean.max():.0f}"


def suite_cells():
    """(env, setting) -> seeds of the suite's runs: TRPO at v2 and at v1, and the peer."""
    return {**cells_of(reproduce.paper()), **cells_of(reproduce.suite_v1()),
            **cells_of(reproduce.peer()), **cells_of(reproduce.suite_peer()),
            **cells_of(reproduce.suite())}


SUITE_SIDES = (("trpo_v2", "ours (v2)"), ("trpo", "ours (v1)"), (reproduce.PEER, "peer"))


def suite_block(runs, last):
    cells, rows = suite_cells(), []
    for env in reproduce.SUITE:
        side = {s: pick(runs, {(env, s): cells.get((env, s), [])}) for s, _ in SUITE_SIDES}
        v2, v1, peer = (side[s] for s, _ in SUITE_SIDES)
        finals = {s: [final_eval(r, last) for r in rs] for s, rs in side.items()}
        minus = {s: fmt_diff(finals[s], finals["trpo_v2"]) if finals[s] and v2 else ("", "")
                 for s in side if s != "trpo_v2"}  # v2 minus each other side, once both ran
        ci_and_n = [0, 2]  # v1 and the peer: no median column
        rows.append([env, *finals_text(v2, last), *(finals_text(v1, last)[i] for i in ci_and_n),
                     *minus["trpo"], *(finals_text(peer, last)[i] for i in ci_and_n),
                     *minus[reproduce.PEER],
                     " / ".join(best_mean_eval(rs) or "-" for rs in side.values()),
                     TIANSHOU[env], BASELINES.get(env, "")])
    return table(["env", "ours (v2): final eval [95% t-CI]", "median", "seeds",
                  "ours (v1): final eval [95% t-CI]", "seeds",
                  "v2 - v1 [Welch 95% CI]", "p (Welch, unadjusted)",
                  "peer sb3-contrib: final eval [95% t-CI]", "seeds",
                  "v2 - peer [Welch 95% CI]", "p (Welch, unadjusted)",
                  "max of the seed-mean eval curve: v2 / v1 / peer",
                  ("Tianshou TRPO (v3 envs): max over training of the 10-seed mean eval, "
                   "+- std over seeds"), ("OpenAI Baselines TRPO (v1 or v2 envs), read off "
                  "its plots at 1M steps")], rows)


def replication_runs(runs, path=None):
    """(the declaration of experiments/replication.json, (baseline, setting), side -> its
    finished runs, complete: whether every declared run of both sides has finished)."""
    decl = reproduce.read_json(path or reproduce.REPLICATION)
    sides = (decl["baseline"], decl["setting"])
    runs = [r for r in runs if not r.in_progress]  # a run still going has no final score
    finished = {s: pick(runs, {(decl["env"], s): decl["seeds"]}) for s in sides}
    return decl, sides, finished, all(len(v) == len(decl["seeds"]) for v in finished.values())


def replication_block(runs, path=None):
    """The pre-declared replication (experiments/replication.json): its runs so far, and its
    one Welch test once every run of both sides has finished (no look at the estimates
    before: the declaration fixed the seeds, not a stopping rule)."""
    decl, sides, finished, complete = replication_runs(runs, path)
    env, seeds = decl["env"], decl["seeds"]
    power = decl["power"]
    declared = (f"Declared: `{decl['setting']}` ({flags_text(decl['setting'])}) against "
             f"`{decl['baseline']}` on {env}, seeds {reproduce.seeds_text(seeds)}, "
             f"{len(seeds)} a side; a two-sided Welch test on the final eval return, alpha "
             f"{decl['alpha']}. Power from the committed runs' pooled seed-to-seed std "
             f"({power['pooled_sd']:.0f}): {power['power_at_15_percent']:.2f} for a 15% "
             f"difference ({0.15 * power['baseline_mean']:.0f}), 0.8 for "
             f"{power['detectable_at_power_0.8']:.0f}.")
    lines = [declared, ""]
    if not complete:
        return lines + table(["setting", "runs finished"],
                             [[s, f"{len(finished[s])} of {len(seeds)}"] for s in sides]) + [
            "", "The test is reported once all runs have finished."]
    finals = {s: [final_eval(r, decl["last_evals"]) for r in finished[s]] for s in sides}
    diff, p = fmt_diff(finals[decl["baseline"]], finals[decl["setting"]])
    return lines + table(["setting", "seeds", "final eval [95% t-CI]", "median",
                          "seed-to-seed std", f"seeds > {WALKS:.0f}",
                          f"{decl['setting']} - {decl['baseline']} [Welch 95% CI]", "p (Welch)"],
                         [[s, len(finals[s]), fmt_ci(finals[s]), f"{np.median(finals[s]):.0f}",
                           f"{np.std(finals[s], ddof=1):.0f}",
                           f"{sum(v > WALKS for v in finals[s])}/{len(finals[s])}",
                           *((diff, p) if s == decl["setting"] else ("", ""))] for s in sides])


def swimmer_gamma_block(runs, last):
    """The diagnostic of the peer's Swimmer-v5 lead (group swimmer-gamma): TRPO at v2 with the
    peer's gamma 0.9999 beside TRPO at v2 (0.99) on the same seeds, and the peer; each against
    ours at 0.99 (Welch, unadjusted), once every run of the diagnostic has finished."""
    env, ours = "Swimmer-v5", "trpo" + reproduce.V2
    cells = {**{c: k for c, k in cells_of(reproduce.suite()).items() if c == (env, ours)},
             **cells_of(reproduce.swimmer_gamma()),
             **{c: k for c, k in cells_of(reproduce.suite_peer()).items() if c[0] == env}}
    finals = {s: [final_eval(r, last) for r in pick(runs, {(e, s): k})]
              for (e, s), k in cells.items()}
    wanted = {s: len(k) for (_, s), k in cells.items()}
    if any(len(finals[s]) < n for s, n in wanted.items()):
        return table(["setting", "runs finished"],
                     [[label(s), f"{len(finals[s])} of {n}"] for s, n in wanted.items()]) + [
            "", "The comparison is shown once every run has finished."]
    peer = reproduce.PEER
    rows = [[label(s), flags_text(s) or "(the v2 defaults)", reproduce.seeds_text(k),
             fmt_ci(finals[s]), ", ".join(f"{v:.0f}" for v in finals[s]),
             *(fmt_diff(finals[ours], finals[s]) if s != ours else ("", "")),
             *(fmt_diff(finals[peer], finals[s]) if s != peer else ("", ""))]
            for (_, s), k in cells.items()]
    return table([env, "flags", "seeds", "final eval [95% t-CI]", "per seed",
                  f"minus {label(ours)} [Welch 95% CI]", "p", "minus the peer [Welch 95% CI]",
                  "p"], rows)


def verdict_of(diff, p, alpha=0.05):
    return "level" if not p < alpha else "helps" if diff > 0 else "hurts"


def suite_ou_tests(runs, path=None):
    """The pre-declared comparisons of experiments/suite_ou.json on the finished runs:
    (declaration, {(env, setting): finals}, tests), tests None until every run has finished,
    else one (env, setting, diff, low, high, p, Holm p, verdict) per comparison."""
    decl = reproduce.read_json(path or reproduce.SUITE_OU)
    v2, seeds = reproduce.V2, decl["seeds"]
    finished = [r for r in runs if not r.in_progress]
    sides = [decl["baseline"], *decl["settings"]]
    finals = {(env, s): [final_eval(r, decl["last_evals"])
                         for r in pick(finished, {(env, s + v2): seeds})]
              for env in decl["envs"] for s in sides}
    if any(len(v) < len(seeds) for v in finals.values()):
        return decl, finals, None
    pairs = [(env, s) for env in decl["envs"] for s in decl["settings"]]
    welches = [welch(finals[env, decl["baseline"]], finals[env, s]) for env, s in pairs]
    adjusted = holm([w[3] for w in welches], family=len(pairs))  # NaN p: counted as 1
    tests = []
    for (env, s), (diff, low, high, p), p_holm in zip(pairs, welches, adjusted):
        tests.append((env, s, diff, low, high, p, p_holm, verdict_of(diff, p_holm, decl["alpha"])))
    return decl, finals, tests


def suite_ou_block(runs, path=None):
    """The declared comparisons: runs finished per cell until all are in, then the 12-row
    Holm table."""
    decl, finals, tests = suite_ou_tests(runs, path)
    base, n = decl["baseline"], len(decl["seeds"])
    declared = (f"Declared in experiments/suite_ou.json before its first run: at the v2 "
                f"defaults, on seeds {reproduce.seeds_text(decl['seeds'])}, each setting "
                f"against {label(base)} on the same env, a two-sided Welch test on the final "
                f"eval return, Holm over the {len(decl['envs']) * len(decl['settings'])} "
                f"comparisons, alpha {decl['alpha']}.")
    lines = [declared, ""]
    if tests is None:
        return lines + table(["env", *(f"{label(s)} (v2): runs finished" for s in
                                       (base, *decl["settings"]))],
                             [[env, *(f"{len(finals[env, s])} of {n}" for s in
                                      (base, *decl["settings"]))] for env in decl["envs"]]) + [
            "", "The tests are reported once every run has finished."]
    rows = [[env, label(s), flags_text(s), fmt_ci(finals[env, base]), fmt_ci(finals[env, s]),
             f"{diff:+.0f}" + ("" if math.isnan(low) else f" [{low:+.0f}, {high:+.0f}]"),
             fmt_p(p), fmt_p(p_holm), verdict]
            for env, s, diff, low, high, p, p_holm, verdict in tests]
    return lines + table(["env", "setting", "flags", f"{label(base)} (v2): final eval [95% t-CI]",
                          "setting (v2): final eval [95% t-CI]",
                          f"setting - {label(base)} [Welch 95% CI]", "p (Welch)", "p (Holm)",
                          "verdict"], rows)


# The seeds the aggregate and the profile take of each, the same number on every env (the
# suite table shows v1 on its own cells' seeds: Walker2d-v5's paper group has 10).
AGGREGATE_SEEDS = {"trpo": range(3), "trpo_v2": range(3, 8), reproduce.PEER: range(3)}


def v1_answers(runs, last, conf_path=None):
    """{(env, setting): (verdict, its text)} of the study at the v1 defaults, for the settings
    of experiments/suite_ou.json: the paper's strategy from the paper group (its one test per
    env, Welch), the repair from the confirmation (Holm over its family), on finished runs."""
    finished = [r for r in runs if not r.in_progress]
    paper = dict(sections()[0][2])
    answers = {}
    for env in reproduce.ENVS:
        base, ou = (pick(finished, {(env, s): paper.get((env, s), [])}) for s in ("trpo",
                                                                                  "trpo_ou"))
        if base and ou and len(base) == len(paper[env, "trpo"]) \
                and len(ou) == len(paper[env, "trpo_ou"]):
            diff, _, _, p = welch([final_eval(r, last) for r in base],
                                  [final_eval(r, last) for r in ou])
            answers[env, "trpo_ou"] = (verdict_of(diff, p), (f"{diff:+.0f}, p {fmt_p(p)} "
                                                             f"(paper group, {len(ou)} seeds)"))
    conf = reproduce.load_confirmation(conf_path)
    if conf:
        _, tests, adjusted, complete = confirmation_results(runs, conf, last)
        for (env, a, b, na, _, diff, _, _, _), p_holm in zip(tests, adjusted):
            if complete and b == "trpo":
                answers[env, a] = (verdict_of(diff, p_holm), (f"{diff:+.0f}, Holm p "
                                   f"{fmt_p(p_holm)} (confirmation, {na} seeds)"))
    return answers


def ou_answer_block(runs, path=None, last=3):
    """The README's answer per env: each declared setting's verdict with its Holm p and the
    difference, once every run of experiments/suite_ou.json has finished; beside it the
    study's answer at v1 where it has one, and where the two differ."""
    decl, finals, tests = suite_ou_tests(runs, path)
    v1 = v1_answers(runs, last)
    if tests is None:
        done, planned = sum(map(len, finals.values())), len(finals) * len(decl["seeds"])
        return [f"Not yet: {done} of its {planned} runs have finished (it waits for all)."]
    by = {(env, s): (verdict, f"**{verdict}**: {diff:+.0f}, Holm p {fmt_p(p_holm)}")
          for env, s, diff, _, _, _, p_holm, verdict in tests}
    settings = decl["settings"]
    header = ["env", *(f"{label(s)} (`{' '.join(flags)}`), at v2, minus TRPO"
                       for s, flags in settings.items()),
              *(f"{label(s)} at v1 (the study)" for s in settings)]
    rows = [[env, *(by[env, s][1] for s in settings),
             *(f"**{v1[env, s][0]}**: {v1[env, s][1]}" if (env, s) in v1 else "-"
               for s in settings)] for env in decl["envs"]]
    both = [(env, s) for env in decl["envs"] for s in settings if (env, s) in v1]
    differ = [f"{label(s)} on {env} ({v1[env, s][0]} at v1, {by[env, s][0]} at v2)"
              for env, s in both if v1[env, s][0] != by[env, s][0]]
    if not both:
        return table(header, rows)
    return table(header, rows) + ["", ("The answer differs between the v1 and v2 defaults for "
                                       + "; ".join(differ) + ".") if differ else
                                  "Where the study has an answer at v1, v2 gives the same one."]


RANDOM_SCORES = Path(reproduce.ROOT) / "results" / "random_scores.json"


def normalised_scores(runs, settings, last, random_path=None):
    """{setting: {env: (final eval - random) / (the peer's mean final eval there - random)}}
    over the suite's envs where the peer and every one of ``settings`` have finished runs
    (AGGREGATE_SEEDS): a uniform-random policy scores 0 and the peer 1, whatever the sign of
    the env's returns (Agarwal et al.'s min-max; ``random`` from experiments/random_scores.py).
    An env where the peer is no better than random has no such scale and is left out."""
    random = reproduce.read_json(random_path or RANDOM_SCORES)["scores"]
    cells = {cell: [k for k in seeds if k in AGGREGATE_SEEDS.get(cell[1], seeds)]
             for cell, seeds in suite_cells().items()}
    by = {(env, s): [final_eval(r, last) for r in pick(runs, {(env, s): cells.get((env, s), [])})]
          for env in reproduce.SUITE for s in (*settings, reproduce.PEER)}
    envs = [env for env in reproduce.SUITE if all(by[env, s] for s in (*settings,
                                                                        reproduce.PEER))]
    for env in [env for env in envs if np.mean(by[env, reproduce.PEER]) <= random[env]]:
        warn(f"{env}: the peer's mean is no better than random, so it has no normalised scores")
        envs.remove(env)
    return {s: {env: (np.array(by[env, s]) - random[env])
                / (np.mean(by[env, reproduce.PEER]) - random[env]) for env in envs}
            for s in settings}


def iqm_interval(scores_by_env, resamples=2000, seed=0):
    """Interquartile mean of all runs' normalised scores, and its 95% stratified-bootstrap
    interval (Agarwal et al. 2021): scipy.stats.bootstrap resamples each env's runs within
    that env. NaN interval where an env has a single run (nothing to resample)."""
    samples = list(scores_by_env.values())

    def iqm(*xs, axis=-1):
        return stats.trim_mean(np.concatenate(xs, axis=axis), 0.25, axis=axis)
    point = float(iqm(*samples))
    if any(len(x) < 2 for x in samples):
        return point, math.nan, math.nan
    boot = stats.bootstrap(samples, iqm, n_resamples=resamples, method="percentile",
                           random_state=np.random.default_rng(seed))
    return point, float(boot.confidence_interval.low), float(boot.confidence_interval.high)


def aggregate_block(runs, last):
    """The IQM of peer-normalised final scores, v2 and v1, each over the envs where it and
    the peer have finished runs, with its stratified-bootstrap interval."""
    rows = []
    for setting, name in SUITE_SIDES[:2]:
        scores = normalised_scores(runs, [setting], last)[setting]
        if scores:
            point, low, high = iqm_interval(scores)
            interval = "" if math.isnan(low) else f" [{low:.2f}, {high:.2f}]"
            rows.append([name.split()[1].strip("()"), ", ".join(scores),
                         sum(len(v) for v in scores.values()), f"{point:.2f}{interval}"])
    if not rows:
        return ["No env has finished runs of both ours and the peer yet."]
    return table(["defaults", "envs", "runs",
                  ("IQM of (final eval - random) / (peer mean - random) [95% stratified "
                  "bootstrap CI]")], rows)


def noise_runs(runs, env, ref):
    """The runs whose seed-to-seed std is the defaults rule's noise on ``env``: every
    finished run there of the reference setting, whichever group it came from."""
    return [r for r in runs if r.env == env and r.setting == ref and not r.in_progress]


def defaults_rule(runs, path=None, recorded=None):
    """The pre-declared rule of experiments/defaults.json on the finished runs: per candidate
    (v1 first) and env, the mean final eval; its eligibility and IQM of peer-normalised
    scores; and the choice, None until every run the rule names has finished. Once the
    choice is recorded (``recorded``, experiments/defaults_choice.json), each env's noise is
    the recorded one: v1 TRPO runs that land later (the replication's) do not move it.

    Returns (envs, rows, noise, peer means, choice, runs missing); a row is (setting, flags,
    {env: finals}, eligible, iqm). Candidates that tie on the IQM and on the number of
    settings changed go in the file's order."""
    decl = reproduce.read_json(path or reproduce.DEFAULTS)
    recorded = recorded if recorded is not None else Path(reproduce.DEFAULTS_CHOICE)
    envs, seeds, last = decl["envs"], decl["seeds"], 3
    finished = [r for r in runs if not r.in_progress]

    def finals(env, setting, seeds):
        return np.array([final_eval(r, last) for r in pick(finished, {(env, setting): seeds})])
    ref = decl["reference"]["setting"]
    candidates = {ref: [], **decl["candidates"]}
    by = {s: {env: finals(env, s, seeds) for env in envs} for s in candidates}
    peer = {env: finals(env, decl["peer"]["setting"], decl["peer"]["seeds"]) for env in envs}
    noise = {env: np.std(v, ddof=1) if len(v) > 1 else math.nan for env in envs
             for v in [np.array([final_eval(r, last) for r in noise_runs(runs, env, ref)])]}
    if Path(recorded).is_file():  # "" for none
        noise = {env: reproduce.read_json(recorded)["noise"][env]["sd"]
                 for env in envs}
    missing = sum(len(seeds) - len(v) for s in by for v in by[s].values()) + sum(
        len(decl["peer"]["seeds"]) - len(v) for v in peer.values())
    rows = []
    for s, flags in candidates.items():
        have = [env for env in envs if len(by[s][env]) and len(by[ref][env])]
        eligible = s == ref or all(by[s][env].mean() >= by[ref][env].mean() - noise[env]
                                   for env in have)  # NaN noise (under 2 runs): not yet
        scored = [by[s][env] / peer[env].mean() for env in envs if len(peer[env])]
        iqm = stats.trim_mean(np.concatenate(scored), 0.25) if any(map(len, scored)) \
            else math.nan
        rows.append((s, flags, by[s], eligible, iqm))
    choice = None
    if missing == 0:  # eligible, then the highest IQM, then fewer changes, v1 first
        best = max((r for r in rows if r[3]), key=lambda r: (r[4], -len(r[1])))
        choice = best[0]
    return envs, rows, noise, {env: v.mean() if len(v) else math.nan
                               for env, v in peer.items()}, choice, missing


def defaults_block(runs, path=None):
    envs, rows, noise, peer, choice, missing = defaults_rule(runs, path)
    short = [env.split("-")[0] for env in envs]

    def cell(v):
        return "" if not len(v) else f"{v.mean():.0f}" + (f" ({len(v)})" if len(v) < 3 else "")
    lines = table(["candidate", "flags", *(f"{e}: mean final eval" for e in short),
                   "eligible", "IQM of final eval / peer mean"],
                  [["v1" if s == "trpo" else s, flags_text(s) or "(the v1 defaults)",
                    *(cell(by[env]) for env in envs),
                    "" if not any(map(len, by.values())) else "yes" if ok else "no",
                    "" if math.isnan(iqm) else f"{iqm:.2f}"]
                   for s, _, by, ok, iqm in rows]
                  + [["noise: sd of all v1 runs", "", *("" if math.isnan(noise[e]) else
                                                        f"{noise[e]:.0f}" for e in envs), "", ""],
                     ["peer sb3-contrib: mean", "", *("" if math.isnan(peer[e]) else
                                                      f"{peer[e]:.0f}" for e in envs), "", ""]])
    lines.append("")
    if choice is None:
        lines.append(f"Seeds per cell in brackets where fewer than 3 have finished. The rule "
                     f"chooses once every run it names has finished: {missing} to go; until "
                     "then 'eligible' and the IQM are of the runs so far.")
    else:
        lines.append(f"The rule's choice: **{'v1' if choice == 'trpo' else choice}** "
                     f"({flags_text(choice) or 'the v1 defaults'}).")
    return lines


def draws_block(runs, reruns, last):
    """Humanoid-v5 TRPO drawn twice on seeds 0-4 (and 4 more seeds of the second draw),
    and each setting of seeds 0-4 against each draw (Welch, unadjusted)."""
    def finals(rs):
        return [final_eval(r, last) for r in rs]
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


def span(values, spec):
    """'lo-hi' of the values as formatted, or the one value when both read the same."""
    lo, hi = format(min(values), spec), format(max(values), spec)
    return lo if lo == hi else f"{lo}-{hi}"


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


def seeds_block(runs, last):
    """Walker2d-v5 seeds 0-9: final and best evaluation return of TRPO and TRPO + OU."""
    def of(setting, k):
        r = pick(runs, {("Walker2d-v5", setting): [k]})
        return [f"{final_eval(r[0], last):.0f}", f"{r[0].eval_return.max():.0f}"] if r else ["", ""]
    return table(["seed", "TRPO final", "TRPO best", "TRPO + OU final", "TRPO + OU best"],
                 [[k, *of("trpo", k), *of("trpo_ou", k)] for k in range(10)])


def pooled_block(runs, last):
    """Walker2d-v5, every finished seed of start_p0.25 against every one of TRPO (not
    pre-declared). The replication's seeds join only once all its runs are in: before, the
    pooled estimate would show a piece of its result ahead of its one test."""
    env, rows = "Walker2d-v5", []
    replication = set(reproduce.replication())
    finished = {(r.env, r.setting, r.seed) for r in runs if not r.in_progress}
    held = set() if replication <= finished else {k for _, _, k in replication}
    runs = [r for r in runs if r.env == env and r.seed not in held]
    base = [final_eval(r, last) for r in runs if r.setting == "trpo"]
    for setting in ("trpo", "start_p0.25"):
        rs = [r for r in runs if r.setting == setting]
        xs = [final_eval(r, last) for r in rs]
        diff = fmt_diff(base, xs) if setting != "trpo" else ("", "")
        rows.append([label(setting), reproduce.seeds_text(r.seed for r in rs), fmt_ci(xs),
                     *diff])
    return table(["Walker2d-v5", "seeds", "final eval [95% t-CI]", "minus TRPO [Welch 95% CI]",
                  "p"], rows) + ([] if not held else [
        "", "(The replication's seeds join this table once all its runs are in.)"])


def runtime_block(runs, results):
    """Training wall-clock of the finished runs of plain TRPO, from progress.csv's time_s."""
    rows = []
    for env in ordered({r.env for r in runs}, PAPER_FIGURES):
        rs = [r for r in runs if r.env == env and r.setting == "trpo"]
        if rs:
            minutes = np.array([progress_column(results, r, "time_s")[-1] for r in rs]) / 60
            rows.append([env, len(rs), f"{np.median(minutes):.1f}", span(minutes, ".1f")])
    return table(["env", "TRPO runs (v1)", "minutes to 1M steps, median", "min-max"], rows)


def ou_std_block(theta=0.15, sigma=0.2, dt=0.01):
    """Std of the OU noise (in action half-ranges) k steps after a start at x0 = 0: the
    exact transition's variance sigma^2 (1 - e^(-2 theta dt k)) / (2 theta)."""
    stationary = OUNoise(1, theta=theta, sigma=sigma, dt=dt).stationary_std
    rows = [[k, f"{stationary * math.sqrt(1 - math.exp(-2 * theta * dt * k)):.3f}"]
            for k in (1, 10, 100)]
    return table([f"steps after x0 = 0 (theta {theta}, sigma {sigma}, dt {dt})", "std"],
                 rows + [["stationary", f"{stationary:.3f}"]])


# Each setting's value in the best TRPO implementations (sb3-contrib with the rl-zoo's MuJoCo
# block, Tianshou, Spinning Up, OpenAI Baselines' trpo_mpi), as their code and configs set it.
ELSEWHERE = {
    "batch_steps": "sb3 2048 (zoo 2 envs x 1024); Tianshou 1024 (16 envs x 64); Spinning Up "
                   "4000; Baselines 1024",
    "gamma": "0.99 in all four",
    "gae_lambda": "sb3, Tianshou 0.95; Spinning Up 0.97; Baselines 0.98",
    "max_kl": "0.01 in all four",
    "damping": "0.1 in all four",
    "cg_iters": "sb3 15 (zoo 25); Tianshou, Spinning Up, Baselines 10",
    "backtrack_iters": "10 in all four",
    "backtrack_coef": "0.8; Baselines 0.5",
    "hidden": "64,64 tanh; Baselines 32,32",
    "log_std_init": "sb3 0; Tianshou, Spinning Up -0.5",
    "vf_lr": "Adam 1e-3 in all four",
    "vf_epochs": "sb3 10 (zoo 20); Tianshou 20 full-batch steps; Spinning Up 80 full-batch "
                 "steps; Baselines 5",
    "vf_minibatch": "sb3 128; Baselines 64; Tianshou, Spinning Up the full batch",
    "norm_obs": "zoo, Tianshou, Baselines (clip 5); not Spinning Up",
    "norm_reward": "zoo, Tianshou; not Spinning Up, Baselines",
    "obs_clip": "zoo 10; Baselines 5",
    "reward_clip": "zoo 10",
    "ou_theta": "usually 0.15 (DDPG; Baselines, SB3, Tianshou, garage); the paper gives none",
    "ou_sigma": "usually 0.2 to 0.3; the paper gives none",
    "ou_dt": "usually 1e-2, as the paper says",
    "warmup_steps": "the paper gives no T; longer warm-ups fall before their episode starts "
                    "(docs/implementation.md)",
}
TABLE_SETTINGS = ["batch_steps", "gamma", "gae_lambda", "max_kl", "damping", "cg_iters",
                  "backtrack_iters", "backtrack_coef", "hidden", "log_std_init", "vf_lr",
                  "vf_epochs", "vf_minibatch", "norm_obs", "norm_reward", "obs_clip",
                  "reward_clip", "ou_theta", "ou_sigma", "ou_dt", "warmup_steps"]


def defaults_table(newest=None, v1=None, name=None):
    """Every TRPO and OU default of trpo_ou.py (or ``newest``, the set called ``name``): its
    value, the study's v1 where it differs (``v1``: the values in which v1 differs) and why
    (the candidate of experiments/defaults.json that changed it), and the values of the best
    implementations."""
    if newest is None:
        import trpo_ou  # only here: it brings torch
        newest = {f.name: f.default for f in dataclasses.fields(trpo_ou.Config)}
        v1, name = trpo_ou.DEFAULTS["v1"], trpo_ou.Config.defaults
    v1 = {**newest, **v1}
    decl = reproduce.read_json(reproduce.DEFAULTS)
    changes = {k: v for k, v in newest.items() if v1[k] != v}
    chosen = [c for c, flags in decl["candidates"].items()  # the candidate that made them
              if {f[2:].replace("-", "_"): float(v) for f, v in zip(flags[::2], flags[1::2])}
              == changes]
    why = decl["why"][chosen[0]] if chosen else ""
    rows = []
    for key in TABLE_SETTINGS:
        changed = key in changes
        flag = f"--{key.replace('_', '-')}"
        if isinstance(newest[key], bool):
            flag += f" / --no-{flag[2:]}"
        rows.append([f"`{flag}`", f"{newest[key]}",
                     f"{v1[key]}" if changed else "the same", why if changed else "",
                     ELSEWHERE.get(key, "")])
    return table(["setting", f"default ({name})", "v1 (the study)",
                  "why it changed", "in the best implementations"], rows)


def file_block(path):
    """A committed file that a script writes: its table lines, else all of it as text."""
    text = Path(path).read_text()
    rows = [line for line in text.splitlines() if line.startswith("|")]
    return rows or ["```text", *text.rstrip("\n").splitlines(), "```"]


def provenance(results):
    """results/PROVENANCE.md: the code commit of each cell's finished runs, from their
    config.json (a run still going is left out, as from every docs block)."""
    cells = {}
    for path in sorted(Path(results).glob("**/seed*/config.json")):
        try:
            config = reproduce.read_json(path)
            config.get("total_steps")
        except (ValueError, AttributeError):  # load_runs has said so
            continue
        if not reproduce.is_finished(str(path.parent), config.get("total_steps", math.inf)):
            continue
        code = config.get("code") or {}
        commit, clean = code.get("commit"), code.get("clean")
        state = ("unknown" if commit is None else
                 f"{commit}" + {True: "", False: ", tree not clean", None: ", clean: unknown"}[clean])
        cell = str(path.parent.parent.relative_to(results))
        cells.setdefault((cell, state), []).append(int(path.parent.name[len("seed"):]))
    rows = [[cell, reproduce.seeds_text(seeds), state]
            for (cell, state), seeds in sorted(cells.items())]
    return "\n".join([
        "# Provenance of the committed runs", "",
        ("The code commit that ran each run, from the `code` field of its config.json "
         "(`commit`, and `clean`: whether the working tree had no uncommitted change); "
         "\"unknown\" where nobody can tell. Written by `python plot.py --docs`."), "",
        *table(["cell", "seeds", "code commit"], rows)]) + "\n"


def docs_blocks(results, last, runs=None):
    """name -> a function giving the block's lines; each reads only committed files.
    ``runs``: load_runs(results), where the caller has it."""
    runs = [r for r in (load_runs(results) if runs is None else runs) if not r.in_progress]
    reruns = [r for r in load_runs(Path(results) / "reruns") if not r.in_progress]
    blocks = {key: (lambda c=cells, rf=refs, k=key: section_lines(runs, k, c, rf, last))
              for key, _, cells, refs in sections()}
    blocks.update({"suite": lambda: suite_block(runs, last),
                   "replication": lambda: replication_block(runs),
                   "aggregate": lambda: aggregate_block(runs, last),
                   "defaults_rule": lambda: defaults_block(runs),
                   "suite_ou": lambda: suite_ou_block(runs),
                   "ou_answer": lambda: ou_answer_block(runs),
                   "defaults_table": defaults_table,
                   "draws": lambda: draws_block(runs, reruns, last),
                   "marks": lambda: marks_block(runs, reruns),
                   "warmup": lambda: warmup_block(runs, results),
                   "seeds": lambda: seeds_block(runs, last),
                   "pooled": lambda: pooled_block(runs, last),
                   "swimmer_gamma": lambda: swimmer_gamma_block(runs, last),
                   "runtime": lambda: runtime_block(runs, results),
                   "ou_std": ou_std_block})
    return blocks


def refresh_docs(root=".", results="results", last=3, write=True, runs=None):
    """Rewrite every block of README.md and docs/*.md, and results/PROVENANCE.md; return the
    files whose text changed (all of them are left as they were when write is False)."""
    root = Path(root)
    blocks = docs_blocks(root / results, last, runs)
    changed = []

    def fill(match):
        name = match.group(2)
        if name.startswith("file:"):
            lines = file_block(root / name[len("file:"):])
        elif name in blocks:
            lines = blocks[name]()
        else:
            raise KeyError(f"unknown block {name!r}")
        return match.group(1) + "\n".join(lines) + "\n" + match.group(4)

    texts = {path: BLOCK.sub(fill, path.read_text())
             for pattern in DOC_FILES for path in sorted(root.glob(pattern))}
    texts[root / results / "PROVENANCE.md"] = provenance(root / results)
    for path, text in texts.items():
        if not path.exists() or path.read_text() != text:
            if write:
                try:
                    write_file(path, lambda f, text=text: f.write(text))
                except OSError as e:  # a full disk: say which files are new already
                    done = ", ".join(os.path.relpath(p, root) for p in changed)
                    e.strerror = (f"{e.strerror or e}" + (f" (rewritten before it: {done}; the "
                                  "same command writes the rest)" if done else ""))
                    raise
            changed.append(path)
    return changed


# --------------------------------------------------------------------------- main
def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default="results", help="folder of <env>/<setting>/seed<k>/")
    p.add_argument("--figures", default="figures", help="output folder")
    p.add_argument("--last", type=int, default=3, help="evaluations averaged as final return")
    p.add_argument("--docs", action="store_true",
                   help="only rewrite the tables of README.md and docs/ (between their "
                   "BEGIN/END markers) and results/PROVENANCE.md, from finished runs")
    p.error = lambda message: sys.exit(f"plot.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    if args.last < 1:
        p.error("--last must be at least 1")
    if args.docs and args.last != 3:  # the docs' prose and the declarations say 3
        p.error("--docs writes the committed tables, whose final eval is the mean of the last "
                "3 evaluations: --last does not go with it")
    if not Path(args.results).is_dir():
        p.error(f"--results {args.results} is not a folder")
    if not args.figures.strip():
        p.error("--figures: an empty path")
    args.results = str(Path(args.results).resolve())  # from here: --docs works from the root
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C
    try:
        draw(args)
    except OSError as e:  # a folder that cannot be written, a full disk: the old files stay
        sys.exit(f"plot.py: error: {e.strerror or e}: {e.filename or args.figures}")
    except reproduce.DamagedFile as e:  # BadInput too
        sys.exit(f"plot.py: error: {e}")
    except KeyboardInterrupt:
        sys.exit("plot.py: interrupted; every file it wrote is whole, the others as they were")
    finally:
        signal.signal(signal.SIGTERM, previous)


def draw(args):
    if args.docs:
        root = Path(__file__).resolve().parent
        runs = load_runs(args.results)
        if not any(not r.in_progress for r in runs):  # before any write
            raise BadInput(f"no finished run under {args.results}: --docs would empty every "
                           "table of README.md and docs/")
        for path in refresh_docs(root, args.results, args.last, runs=runs):
            print(f"wrote {os.path.relpath(path, root)}")
        return
    figures = Path(args.figures)
    if figures.exists() and not figures.is_dir():
        sys.exit(f"plot.py: error: --figures {figures} is not a folder")
    runs = load_runs(args.results)
    starts = Path(args.results) / "start_states.csv"
    start_rows = read_start_states(starts) if starts.exists() else None
    if not runs:  # before any figure is written: figures/ keeps what it has
        sys.exit(f"plot.py: error: no run with evaluations under {args.results}/<env>/<setting>/"
                 "seed<k>/progress.csv; train some first (python experiments/reproduce.py)")
    figures.mkdir(parents=True, exist_ok=True)
    plot_noise_figures(figures)  # needs no results
    cells = {key: c for key, _, c, _ in sections()}
    for env in ordered({r.env for r in runs}, PAPER_FIGURES):
        env_runs = [r for r in runs if r.env == env]
        paper = pick(env_runs, {**cells["paper"], **cells["peer"]})
        if env in PAPER_FIGURES and paper:
            plot_curves(env, paper, figures / PAPER_FIGURES[env],
                        f"{env}: TRPO with and without the OU strategy (the paper's Figure "
                        f"{6 if env == 'Walker2d-v5' else 7})")
        elif env in PAPER_FIGURES:
            warn(f"no paper runs for {env}: {PAPER_FIGURES[env]} not drawn")
        if pick(env_runs, cells["ablation"]):
            plot_curves(env, pick(env_runs, {**cells["paper"], **cells["ablation"]}),
                        figures / f"ablation_{env}.png", f"{env}: each part of the OU strategy "
                        "alone, against TRPO and the whole strategy")
        if pick(env_runs, cells["screen"]):
            plot_strips(pick(env_runs, {**{c: k for c, k in cells["paper"].items()
                                           if c[1] == "trpo"},
                                        **cells["ablation"], **cells["screen"]}),
                        figures / f"sensitivity_{env}.png", args.last, SCREEN_PARTS,
                        f"{env}: sensitivity of each part of the OU strategy")
        conf_runs = pick(env_runs, cells["confirm"])
        chosen = list((reproduce.load_confirmation() or {}).get("settings", {}))
        if any(r.setting in chosen for r in conf_runs):  # not TRPO alone
            plot_curves(env, conf_runs, figures / f"confirmation_{env}.png",
                        f"{env}: confirmation settings against TRPO, fresh seeds")
            seeds = reproduce.seeds_text(
                {k for (e, _), ks in cells["confirm"].items() if e == env for k in ks})
            plot_strips(conf_runs, figures / f"confirmation_final_{env}.png", args.last,
                        [("reference", ["trpo"]), ("chosen by the screening", chosen)],
                        f"{env}: confirmation, final returns (seeds {seeds})")
        if env not in PAPER_FIGURES:  # the suite's tasks, and any other env trained
            plot_curves(env, env_runs, figures / f"curves_{env}.png", env)
    if not any(pick(runs, cells["screen"])):
        warn("no screening runs yet: sensitivity_<env>.png not drawn")
    plot_suite([r for r in runs if not r.in_progress], figures, args.last)
    plot_suite_ou(runs, figures / "suite_ou_final.png")
    plot_replication(runs, figures / "replication_Walker2d-v5.png")
    if start_rows:
        plot_start_states(start_rows, figures / "start_states.png")
    else:
        warn(f"{starts} is absent: start_states.png not drawn")
    table = results_tables(runs, args.last)
    print(table)
    write_file(figures / "results_table.md", lambda f: f.write(table + "\n"))
    print(f"wrote {figures / 'results_table.md'}")


if __name__ == "__main__":
    main()
