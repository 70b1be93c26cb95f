"""Figures and the results table for TRPO with and without the OU sampling strategy.

It reproduces, from the runs that ``experiments/reproduce.py`` writes into
``results/<env>/<variant>/seed<k>/progress.csv``:

* Figures 6 and 7 of "Better Sampling Strategy for Locomotion Control Tasks":
  learning curves on Walker2d-v5 (``fig6_walker2d.png``) and Humanoid-v5
  (``fig7_humanoid.png``), evaluation return (left) and training return (right),
  mean over seeds with a 95% bootstrap band; other envs found go to ``curves_<env>.png``;
* Figures 2 and 3, the paper's illustration of why correlated noise helps: a body pushed
  by white Gaussian noise (``fig2_gaussian_noise.png``) barely moves, one pushed by OU
  noise of the same std (``fig3_ou_noise.png``) travels far;
* a markdown table (stdout and ``results_table.md``): final return, area under the
  evaluation curve, and the difference TRPO + OU minus TRPO with a bootstrap CI and
  Welch's t-test p-value.

    python plot.py [--results results] [--figures figures] [--last 3]
"""

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import EngFormatter

from ou_noise import OUNoise

matplotlib.use("Agg")  # files only, no display needed (pyplot picks its backend lazily)

LABELS = {"trpo": "TRPO", "trpo_ou": "TRPO + OU", "trpo_ou_start": "TRPO + OU start states only",
          "trpo_ou_explore": "TRPO + OU exploration only"}
COLORS = {"trpo": "tab:blue", "trpo_ou": "tab:red", "trpo_ou_start": "tab:orange",
          "trpo_ou_explore": "tab:green"}
PAPER_VARIANTS = ("trpo", "trpo_ou")  # Figures 6 and 7 compare these two; the rest is ablation
PAPER_FIGURES = {"Walker2d-v5": "fig6_walker2d.png", "Humanoid-v5": "fig7_humanoid.png"}
N_BOOT, GRID = 2000, 200


def warn(message):
    print(f"warning: {message}", file=sys.stderr)


# --------------------------------------------------------------------------- loading runs
@dataclass
class Run:
    name: str                # e.g. "Walker2d-v5/trpo/seed0", for messages
    env: str
    variant: str
    last_step: float         # env_steps of the last complete row
    in_progress: bool        # last_step below the budget of config.json
    eval_steps: np.ndarray   # rows with an evaluation
    eval_return: np.ndarray
    train_steps: np.ndarray  # rows where a training episode finished
    train_return: np.ndarray


def read_rows(path):
    """(env_steps, train_return, eval_return) of each parsable row, NaN for empty cells."""
    def num(text):
        return float(text) if text.strip() else math.nan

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
                row_values = (step, num(row[col["train_return"]]), num(row[col["eval_return"]]))
            except (ValueError, KeyError):
                continue
            if not rows or step > rows[-1][0]:  # keep env_steps strictly increasing
                rows.append(row_values)
    return np.array(rows, dtype=float).reshape(-1, 3)


def load_runs(results):
    """Every run under results/<env>/<variant>/seed<k>/ that has at least one evaluation."""
    runs = []
    for path in sorted(Path(results).glob("*/*/seed*/progress.csv")):
        run_dir, name = path.parent, "/".join(path.parent.parts[-3:])
        try:
            rows = read_rows(path)
        except (OSError, UnicodeDecodeError) as e:
            warn(f"run {name}: cannot read progress.csv ({e}): skipped")
            continue
        has_eval, has_train = ~np.isnan(rows[:, 2]), ~np.isnan(rows[:, 1])
        if not has_eval.any():
            warn(f"run {name} has no evaluation yet ({len(rows)} rows): skipped")
            continue
        in_progress = False
        try:  # the budget tells a finished run from one still training
            total = json.loads((run_dir / "config.json").read_text())["total_steps"]
            in_progress = rows[-1, 0] < total
            if in_progress:
                warn(f"run {name} is in progress: {rows[-1, 0]:.0f} of {total} steps")
        except (OSError, ValueError, KeyError, TypeError):
            warn(f"run {name} has no readable config.json: cannot tell if it is finished")
        runs.append(Run(name, run_dir.parts[-3], run_dir.parts[-2], rows[-1, 0], in_progress,
                        rows[has_eval, 0], rows[has_eval, 2], rows[has_train, 0],
                        rows[has_train, 1]))
    return runs


def warn_missing_seeds(runs):
    """Name the seeds a variant lacks that another variant of the same env has."""
    seeds = {}
    for r in runs:
        seeds.setdefault(r.env, {}).setdefault(r.variant, set()).add(r.name.rsplit("/seed", 1)[1])
    for env, by_variant in seeds.items():
        every = set().union(*by_variant.values())
        for variant, have in sorted(by_variant.items()):
            if have != every:
                missing = ", ".join(sorted(every - have, key=int))
                warn(f"{env}/{variant} lacks seed {missing}, which other variants have")


def ordered(keys, first):
    """The paper's envs/variants first, in the paper's order, then the others sorted."""
    return [k for k in first if k in keys] + sorted(set(keys) - set(first))


# --------------------------------------------------------------------------- statistics
def bootstrap_means(values, seed):
    """Means of N_BOOT resamples (with replacement) of the seeds, axis 0 of values.

    A fixed numpy seed makes every figure and table reproducible; different seeds for
    two groups make their resamples independent."""
    values = np.asarray(values, dtype=float)
    idx = np.random.default_rng(seed).integers(0, len(values), size=(N_BOOT, len(values)))
    return values[idx].mean(axis=1)


def ci95(boot):
    return np.percentile(boot, [2.5, 97.5], axis=0)  # percentile bootstrap interval


def betainc(a, b, x):
    """Regularized incomplete beta I_x(a, b), continued fraction by Lentz's method
    (Numerical Recipes, betai/betacf); relative accuracy ~1e-14."""
    if x <= 0.0 or x >= 1.0:
        return 0.0 if x <= 0.0 else 1.0
    if x > (a + 1) / (a + b + 2):  # the fraction converges fast only below this point
        return 1.0 - betainc(b, a, 1.0 - x)
    log_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                 + a * math.log(x) + b * math.log1p(-x))

    def nonzero(v):  # Lentz's guard against a division by zero
        return v if abs(v) > 1e-300 else 1e-300

    c, d = 1.0, 1.0 / nonzero(1.0 - (a + b) * x / (a + 1))
    h = d
    for m in range(1, 1000):
        # Even then odd coefficient of the fraction, NR (6.4.6).
        for aa in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                   -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 / nonzero(1.0 + aa * d)
            c = nonzero(1.0 + aa / c)
            h *= d * c
        if abs(d * c - 1.0) < 1e-15:
            break
    return math.exp(log_front) * h / a


def welch_test(a, b):
    """Two-sided Welch's t-test of mean(b) != mean(a); returns (t, df, p), NaN if undefined."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(a) < 2 or len(b) < 2 or a.var() + b.var() == 0:  # no spread: t is undefined
        return math.nan, math.nan, math.nan
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)  # squared standard errors
    t = (b.mean() - a.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))  # Satterthwaite
    # P(|T| > |t|) for Student's t with df degrees of freedom is I_{df/(df+t^2)}(df/2, 1/2).
    return t, df, betainc(df / 2, 0.5, df / (df + t * t))


# --------------------------------------------------------------------------- learning curves
def smooth(steps, values, window=5):
    """Trailing moving average over `window` iterations: training returns are noisy."""
    window = max(1, min(window, len(values)))
    kernel = np.ones(window) / window
    return steps[window - 1:], np.convolve(values, kernel, mode="valid")


def band(curves, seed):
    """Interpolate each run's (steps, values) onto a common grid; mean and 95% band.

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
    y = np.array([np.interp(grid, s, v) for s, v in curves])
    low, high = ci95(bootstrap_means(y, seed))
    return grid, y.mean(axis=0), low, high


def plot_curves(env, runs, path):
    variants = ordered({r.variant for r in runs}, LABELS)
    longest = max(r.last_step for r in runs)
    short = [r.name for r in runs if r.last_step < 0.99 * longest]
    if short:
        warn(f"{env}: runs shorter than the others, curves cut at the shortest: {', '.join(short)}")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), sharex=True)
    panels = [("evaluation return (mean action)", lambda r: (r.eval_steps, r.eval_return)),
              ("training return (smoothed, 5 iterations)",
               lambda r: smooth(r.train_steps, r.train_return))]
    for ax, (title, curve_of) in zip(axes, panels):
        for i, v in enumerate(variants):
            curves = [curve_of(r) for r in runs if r.variant == v]
            curves = [c for c in curves if len(c[0])]  # a run may have no finished episode yet
            if not curves:
                continue
            grid, mean, low, high = band(curves, seed=i)
            color, label = COLORS.get(v), f"{LABELS.get(v, v)} (n={len(curves)})"
            ax.plot(grid, mean, color=color, label=label, marker="o" if len(grid) == 1 else None)
            ax.fill_between(grid, low, high, color=color, alpha=0.25, linewidth=0)
        ax.set(title=title, xlabel="simulator steps (agent + warm-up)", ylabel="return")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left")
    fig.suptitle(f"{env}: mean over seeds (n in the legends), 95% bootstrap band")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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
        fig.savefig(Path(figures) / name, dpi=120)
        plt.close(fig)


# --------------------------------------------------------------------------- table
def mean_eval_return(run):
    """Area under the eval curve over its steps span: the mean return over the run."""
    span = run.eval_steps[-1] - run.eval_steps[0]
    if span <= 0:
        return run.eval_return[0]
    return np.trapezoid(run.eval_return, run.eval_steps) / span


def fmt_ci(values, seed):
    low, high = ci95(bootstrap_means(values, seed))
    return f"{np.mean(values):.1f} [{low:.1f}, {high:.1f}]"


def fmt_diff(a, b):
    low, high = ci95(bootstrap_means(b, seed=2) - bootstrap_means(a, seed=1))
    p = welch_test(a, b)[2]
    return (f"{np.mean(b) - np.mean(a):+.1f} [{low:+.1f}, {high:+.1f}], "
            f"p {'= n/a' if math.isnan(p) else '< 0.001' if p < 0.001 else f'= {p:.3f}'}")


def results_table(runs, envs, last, last_train=10):
    header = (f"| env | variant | seeds | final return (last {last} evals) | mean eval return (AUC) "
              f"| final training return (last {last_train} iterations) |")
    lines = [header, "|---|---|---|---|---|---|"]
    for env in envs:
        metrics = {}
        for v in ordered({r.variant for r in runs if r.env == env}, LABELS):
            group = [r for r in runs if r.env == env and r.variant == v]
            metrics[v] = ([r.eval_return[-last:].mean() for r in group],
                          [mean_eval_return(r) for r in group],
                          [r.train_return[-last_train:].mean() for r in group])
            running = sum(r.in_progress for r in group)  # their "final" return is not final
            seeds = f"{len(group)}" + (f" ({running} in progress)" if running else "")
            lines.append(f"| {env} | {LABELS.get(v, v)} | {seeds} | "
                         + " | ".join(fmt_ci(m, 0) for m in metrics[v]) + " |")
        for v in [v for v in metrics if v != "trpo" and "trpo" in metrics]:
            lines.append(f"| {env} | {LABELS.get(v, v)} - TRPO | | " + " | ".join(
                fmt_diff(a, b) for a, b in zip(metrics["trpo"], metrics[v])) + " |")
    note = ("Mean across seeds [95% percentile bootstrap CI over seeds]; p: Welch's t-test. "
            "Evaluation: deterministic policy from plain resets; training return: the "
            "training episodes themselves, with the variant's own start states and noise.")
    return "\n".join([*lines, "", note])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default="results", help="folder of <env>/<variant>/seed<k>/")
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
        print(f"error: no run with evaluations under {args.results}/<env>/<variant>/seed<k>/"
              "progress.csv; train some first (python experiments/reproduce.py)", file=sys.stderr)
        sys.exit(1)
    envs = ordered({r.env for r in runs}, PAPER_FIGURES)
    warn_missing_seeds(runs)
    for env, name in PAPER_FIGURES.items():
        if env not in envs:
            warn(f"no results for {env}: {name} not drawn")
    for env in envs:
        env_runs = [r for r in runs if r.env == env]
        paper_runs = [r for r in env_runs if r.variant in PAPER_VARIANTS]
        if paper_runs:
            plot_curves(env, paper_runs, figures / PAPER_FIGURES.get(env, f"curves_{env}.png"))
        if len(paper_runs) < len(env_runs):  # ablation variants: all of them on one figure
            plot_curves(env, env_runs, figures / f"ablation_{env}.png")
    table = results_table(runs, envs, args.last)
    print(table)
    (figures / "results_table.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
