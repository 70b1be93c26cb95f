"""Figures and the results tables of TRPO with and without the OU sampling strategy.

Reads the runs that ``experiments/reproduce.py`` writes into
``results/<env>/<setting>/seed<k>/{progress.csv,config.json}`` and its groups of runs
(paper, ablation, screen, confirm, peer), and writes into ``figures/``:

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
* ``start_states.png``: speed and falls of the start states, from results/start_states.csv;
* ``fig2_gaussian_noise.png``, ``fig3_ou_noise.png``: Figures 2 and 3, a body pushed by white
  Gaussian noise barely moves, one pushed by OU noise of the same std travels far;
* ``results_table.md`` (also printed): per group, every setting found under results/, with
  the final evaluation return (mean, 95% t-interval, median, seeds above 1,000), the area
  under the evaluation curve, the final training return, and the difference from TRPO
  (Welch interval and p-value; Holm-adjusted for the confirmation's comparisons).

Statistics are over seeds (3 to 10): Student-t intervals, Welch's t-test (both from
scipy.stats), Holm's correction, no bootstrap.
Figures or cells whose runs are missing are skipped with a one-line note.

    python plot.py [--results results] [--figures figures] [--last 3]
"""

import argparse
import csv
import json
import math
import os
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
          reproduce.PEER: "sb3-contrib TRPO (rl-zoo settings)"}
COLORS = {"trpo": "tab:blue", "trpo_ou": "tab:red", "trpo_ou_start": "tab:orange",
          "trpo_ou_explore": "tab:green", reproduce.PEER: "tab:gray"}
PAPER_FIGURES = {"Walker2d-v5": "fig6_walker2d.png", "Humanoid-v5": "fig7_humanoid.png"}
WALKS = 1000.0  # final eval return above this: the policy walks from a plain reset
GRID = 200
SAVE = {"dpi": 120, "metadata": {"Software": None}}  # no version stamp: reruns give equal files


def warn(message):
    print(f"note: {message}", file=sys.stderr)


def save(fig, path):
    fig.savefig(path, **SAVE)
    plt.close(fig)
    print(f"wrote {path}")


def label(setting):
    return LABELS.get(setting, setting)


# --------------------------------------------------------------------------- loading runs
@dataclass
class Run:
    env: str
    setting: str
    seed: int
    last_step: float         # env_steps of the last complete row
    in_progress: bool        # last_step below the budget of config.json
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
    with open(path, newline="") as f:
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
    runs, no_eval = [], []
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
        in_progress = False
        try:  # the budget tells a finished run from one still training
            total = json.loads((run_dir / "config.json").read_text())["total_steps"]
            in_progress = rows[-1, 0] < total
        except (OSError, ValueError, KeyError, TypeError):
            warn(f"run {name} has no readable config.json: cannot tell if it is finished")
        runs.append(Run(run_dir.parts[-3], run_dir.parts[-2], seed, rows[-1, 0], in_progress,
                        rows[has_eval, 0], rows[has_eval, 2], rows[has_train, 0],
                        rows[has_train, 1]))
    if no_eval:
        warn(f"{len(no_eval)} runs have no evaluation yet, skipped: {', '.join(no_eval)}")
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
    diff = b.mean() - a.mean()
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
            ("peer", "Peer implementation: sb3-contrib TRPO", cells_of(reproduce.peer()), trpo)]


def pick(runs, cells):
    """The runs that belong to the cells, in the cells' order."""
    return [r for (env, s), seeds in cells.items() for r in runs
            if r.env == env and r.setting == s and r.seed in seeds]


# --------------------------------------------------------------------------- tables
def fmt_ci(values):
    mean, low, high = t_interval(values)
    return f"{mean:.0f}" if math.isnan(low) else f"{mean:.0f} [{low:.0f}, {high:.0f}]"


def fmt_p(p):
    return "n/a" if math.isnan(p) else "< 0.001" if p < 0.001 else f"{p:.3f}"


def fmt_diff(a, b):
    diff, low, high, p = welch(a, b)
    interval = "" if math.isnan(low) else f" [{low:+.0f}, {high:+.0f}]"
    return f"{diff:+.0f}{interval}", fmt_p(p)


def flags_text(setting):
    if setting == reproduce.PEER:
        return "benchmarks/sb3_trpo.py"
    try:
        return f"`{' '.join(reproduce.flags_of(setting))}`" if reproduce.flags_of(setting) else ""
    except (KeyError, ValueError):
        return "?"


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


def confirmation_tests(runs, conf, last):
    """Each comparison of the confirmation file on each env: Welch, then Holm over them all."""
    cells = cells_of(reproduce.confirm())
    finished = [r for r in runs if not r.in_progress]  # a test is on finished runs only
    planned = [(env, a, b) for env in conf["envs"] for a, b in conf.get("comparisons", [])]
    tests = []
    for env, a, b in planned:
        xa = [final_eval(r, last) for r in pick(finished, {(env, a): cells[(env, a)]})]
        xb = [final_eval(r, last) for r in pick(finished, {(env, b): cells[(env, b)]})]
        if xa and xb:
            tests.append((env, a, b, len(xa), len(xb), *welch(xb, xa)))
    if not tests:
        return [f"No confirmation comparison has finished runs yet (of {len(planned)})."]
    adjusted = holm([t[-1] for t in tests], family=len(planned))
    lines = [("| env | comparison | finished seeds | final eval difference [Welch 95% CI] "
              "| p (Welch) | p (Holm) |"), "|---|---|---|---|---|---|"]
    complete = True
    for (env, a, b, na, nb, diff, low, high, p), p_holm in zip(tests, adjusted):
        size_a, size_b = len(cells[(env, a)]), len(cells[(env, b)])
        complete &= na == size_a and nb == size_b
        interval = "" if math.isnan(low) else f" [{low:+.0f}, {high:+.0f}]"
        lines.append(f"| {env} | {label(a)} - {label(b)} | {na} of {size_a} vs {nb} of {size_b} "
                     f"| {diff:+.0f}{interval} | {fmt_p(p)} | {fmt_p(p_holm)} |")
    run = int((~np.isnan([t[-1] for t in tests])).sum())
    all_tested = run == len(planned)
    complete &= all_tested
    tested = ("all are tested" if all_tested else f"{run} can be tested so far, "
              "and the others count as p = 1 until they can")
    lines += ["", (f"Holm's step-down correction over the {len(planned)} pre-declared "
                   "comparisons of experiments/confirmation.json (every comparison on every "
                   f"env); {tested}.")]
    if not complete:
        lines += ["", ("**Interim**: not every confirmation run has finished; these p-values "
                       "are not the confirmation's answer.")]
    return lines


def results_tables(runs, last):
    out = []
    claimed = set()
    conf = reproduce.load_confirmation()
    for key, title, cells, refs in sections():
        claimed |= {(env, s, k) for (env, s), seeds in cells.items() for k in seeds}
        out += ["", f"## {title}", ""]
        if key == "confirm" and conf is None:
            out.append("experiments/confirmation.json is missing: no confirmation yet.")
            continue
        lines, missing = table_rows(runs, cells, refs, last)
        if missing:
            warn(f"{key}: no runs yet for {', '.join(missing)}")
        if not pick(runs, cells):  # only reference rows: nothing of the group to show
            out.append(f"No runs yet (of {sum(map(len, cells.values()))}).")
            continue
        out += HEADER + lines
        if any(c not in cells for c in refs):
            out += ["", "\\* reference rows, from the paper and ablation groups' seeds."]
        if key == "confirm":
            out += ["", *confirmation_tests(runs, conf, last)]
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


def plot_start_states(csv_path, path):
    """Speed of the start states (median, q10-q90, log scale) and the fall fraction."""
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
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


# --------------------------------------------------------------------------- main
def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default="results", help="folder of <env>/<setting>/seed<k>/")
    p.add_argument("--figures", default="figures", help="output folder")
    p.add_argument("--last", type=int, default=3, help="evaluations averaged as final return")
    args = p.parse_args(argv)
    if args.last < 1:
        p.error("--last must be at least 1")
    figures = Path(args.figures)
    figures.mkdir(parents=True, exist_ok=True)
    plot_noise_figures(figures)  # needs no results
    runs = load_runs(args.results)
    if not runs:
        print(f"error: no run with evaluations under {args.results}/<env>/<setting>/seed<k>/"
              "progress.csv; train some first (python experiments/reproduce.py)", file=sys.stderr)
        sys.exit(1)
    cells = {key: c for key, _, c, _ in sections()}
    claimed = {(env, s, k) for c in cells.values() for (env, s), seeds in c.items()
               for k in seeds}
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
        other = [r for r in env_runs if (r.env, r.setting, r.seed) not in claimed]
        if other and env not in PAPER_FIGURES:
            plot_curves(env, other, figures / f"curves_{env}.png", env)
    if not any(pick(runs, cells["screen"])):
        warn("no screening runs yet: sensitivity_<env>.png not drawn")
    starts = Path(args.results) / "start_states.csv"
    if starts.exists():
        plot_start_states(starts, figures / "start_states.png")
    else:
        warn(f"{starts} is absent: start_states.png not drawn")
    table = results_tables(runs, args.last)
    print(table)
    (figures / "results_table.md").write_text(table + "\n")
    print(f"wrote {figures / 'results_table.md'}")


if __name__ == "__main__":
    main()
