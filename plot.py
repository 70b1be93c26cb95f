"""Figures of TRPO with and without the OU sampling strategy: your runs, and the paper's.

    python plot.py RUN_DIR [RUN_DIR ...]  # runs of trpo_ou.py (or folders of them)
    python plot.py [--results results] [--figures figures]  # the paper's figures

Your runs: curves_<env>.png, evaluation (left) and training return (right) against simulator
steps, a line per setting (config.json's variant plus each field in which the env's runs
differ): the mean of its seeds and a 95% Student-t band; into a figures folder beside the
run directories, or --figures.

The paper's, from results/<env>/<setting>/seed<k>/ (experiments/reproduce.py) into figures/:
Figures 6 and 7 (fig6_walker2d.png, fig7_humanoid.png) and 2 and 3 (fig2_gaussian_noise.png,
fig3_ou_noise.png; beside them colored_noise.png, the same argument for 1/f^beta noise).
The study's other figures are experiments/figures.py's, drawn with the helpers here.

experiments/ imports this file, which imports nothing of experiments/ and no scipy: t
quantiles come from a table, T975 (checked against scipy by experiments/test_report.py),
and beyond it from the Cornish-Fisher expansion. Every file is written whole or not at all.
"""

import signal

if __name__ == "__main__":  # Ctrl-C while matplotlib imports ends it (130), no traceback
    signal.signal(signal.SIGINT, signal.SIG_DFL)

import argparse
import csv
import functools
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ou_noise import OUNoise, powerlaw_noise

# --------------------------------------------------------------------------- settings, labels
ROOT = Path(__file__).resolve().parent
STUDY = ROOT / "experiments"  # read as data only: its groups.json
STUDY_STEPS = 1_000_000  # the budget of every run of the study (experiments/reproduce.py's)
LAST_EVALS = 3  # a run's final score: the mean of its last 3 evaluations (every declaration's)
PEER = "sb3_trpo"  # benchmarks/sb3_trpo.py, sb3-contrib's TRPO
V2 = "_v2"  # suffix of a setting at the v2 defaults
LABELS = {"trpo": "TRPO", "trpo_ou": "TRPO + OU", "trpo_ou_start": "TRPO + OU start states only",
          "trpo_ou_explore": "TRPO + OU exploration only",
          PEER: "sb3-contrib TRPO (rl-zoo settings)", "gamma0.9999": "TRPO, gamma 0.9999"}
COLORS = {"trpo": "tab:blue", "trpo_ou": "tab:red", "trpo_ou_start": "tab:orange",
          "trpo_ou_explore": "tab:green", PEER: "tab:gray", "trpo_v2": "tab:purple",
          "trpo_ou_v2": "tab:red", "start_p0.25_v2": "tab:olive", "gamma0.9999_v2": "tab:cyan"}
PAPER_FIGURES = {"Walker2d-v5": "fig6_walker2d.png", "Humanoid-v5": "fig7_humanoid.png"}
WALKS = 1000.0  # final eval return above this: the policy walks from a plain reset
GRID = 200
SAVE = {"dpi": 120, "metadata": {"Software": None}}  # no version stamp: reruns give equal files
# t_{0.975, df} for df = 1..60, scipy.stats.t.ppf(0.975, df) as printed by repr().
T975 = (
    12.706204736174694, 4.302652729749462, 3.1824463052837078, 2.7764451051977934,
    2.5705818356363146, 2.4469118511449786, 2.364624251592784, 2.306004135204166,
    2.262157162798205, 2.228138851986274, 2.200985160091639, 2.1788128296672284,
    2.1603686564627913, 2.144786687917804, 2.131449545559776, 2.1199052992212546,
    2.1098155778333156, 2.1009220402410382, 2.0930240544083087, 2.085963447265864,
    2.0796138447276795, 2.0738730679040254, 2.0686576104190486, 2.0638985616280245,
    2.0595385527532972, 2.0555294386428735, 2.0518305164802846, 2.0484071417952454,
    2.045229642132703, 2.0422724563012378, 2.039513446396408, 2.0369333434601016,
    2.0345152974493383, 2.0322445093177186, 2.030107928250343, 2.0280940009804502,
    2.0261924630291093, 2.0243941639119694, 2.022690920036761, 2.021075390306273,
    2.019540970441376, 2.0180817028184443, 2.016692199227824, 2.0153675744437636,
    2.014103388880846, 2.012895598919429, 2.0117405137297655, 2.010634757624232,
    2.0095752371292392, 2.008559112100761, 2.007583770315836, 2.006646805061688,
    2.0057459953178687, 2.0048792881880564, 2.0040447832891455, 2.003240718847872,
    2.002465459291007, 2.0017174841452356, 2.000995378088267, 2.0002978220142604)
Z975 = 1.959963984540054  # the normal quantile, the limit of T975


def warn(message):
    print(f"note: {message}", file=sys.stderr)


class BadInput(ValueError):
    """An input that does not read as this script expects (one line, naming it)."""


def write_file(path, write, mode="w"):
    """``write(f)`` into a temporary renamed over ``path``: a crash or a full disk leaves the
    file as it was, and no temporary; a link planted as the temporary is refused, never
    followed. trpo_ou.atomic_write's contract, kept here so that plotting imports no torch."""
    tmp = f"{path}.tmp"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0),
                     0o666)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": ""})) as f:
            write(f)
        os.replace(tmp, path)
    except OSError as e:  # it names the file meant, not the temporary
        if e.filename in (None, tmp):
            e.filename, e.filename2 = str(path), None
        raise
    finally:
        if os.path.exists(tmp) and not os.path.islink(tmp):
            os.remove(tmp)


@functools.cache
def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display needed), imported at the
    first figure: reading runs, all that most of experiments/ asks of this file, needs none of
    it, and importing it takes most of a second and a half."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save(fig, path):
    """Lay the figure out and write it (write_file); it is closed either way."""
    try:
        fig.tight_layout()
        write_file(path, lambda f: fig.savefig(f, format=Path(path).suffix[1:], **SAVE), "wb")
    finally:
        pyplot().close(fig)
    print(f"wrote {path}")


def label(setting):
    if setting.endswith(V2):  # the same setting at the v2 defaults
        return f"{label(setting[:-len(V2)])} (v2)"
    return LABELS.get(setting, setting)


def seeds_text(seeds):
    """[0, 1, 2, 5] -> '0-2, 5'."""
    spans = []
    for k in sorted(seeds):
        if spans and k == spans[-1][1] + 1:
            spans[-1][1] = k
        else:
            spans.append([k, k])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def ordered(keys, first):
    """The keys in `first` first, in its order, then the others sorted."""
    return [k for k in first if k in keys] + sorted(set(keys) - set(first))


def shown(path):
    """A path as messages give it: relative to the working folder where it lies inside."""
    rel = os.path.relpath(os.path.abspath(path))
    return str(path) if rel.startswith("..") else rel


def read_json(path):
    """The JSON of ``path``; one that does not parse is a BadInput that names it."""
    try:
        return json.loads(Path(path).read_text())
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError
        raise BadInput(f"{shown(path)} is damaged: {e}") from None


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
    where: str = ""          # its run directory, for a run outside the study's layout
    budget: float = None     # config.json's total_steps (None: unreadable)
    final: float = None      # its final score, computed once: final_eval(run, LAST_EVALS)
    last_evals: int = LAST_EVALS  # the evaluations ``final`` averages

    def __post_init__(self):
        if self.final is None:
            self.final = final_eval(self, self.last_evals)

    @property
    def name(self):
        return self.where or f"{self.env}/{self.setting}/seed{self.seed}"


def read_progress(path, strict=False, columns=("train_return", "eval_return")):
    """(env_steps, *columns) of each row of a progress.csv, the one reader of a run's rows:
    NaN for empty cells or a missing column (the peer's has fewer columns than ours; older
    ones lack some). A row that does not parse (cut short, or not a number) is dropped (the
    study's runs may be being written), or with ``strict`` is a BadInput naming its line."""
    def num(row, col, name):
        text = row[col[name]].strip() if name in col else ""
        return float(text) if text else math.nan

    rows = []
    with open(path, newline="", errors="strict" if strict else "replace") as f:
        reader = csv.reader(f)
        header = next(reader, [])
        col = {name: i for i, name in enumerate(header)}
        if strict and "env_steps" not in col:
            raise BadInput(f"{path} is damaged or empty: no header with env_steps")
        for row in reader:
            try:
                if len(row) != len(header):  # a line cut short by a run still writing
                    raise ValueError(f"{len(row)} cells, the header has {len(header)}")
                step = float(row[col["env_steps"]])
                values = (step, *(num(row, col, name) for name in columns))
            except (ValueError, KeyError) as e:
                if strict:
                    raise BadInput(f"{path}, line {reader.line_num} is damaged ({e})") from None
                continue
            if not rows or step > rows[-1][0]:  # keep env_steps strictly increasing
                rows.append(values)
    return np.array(rows, dtype=float).reshape(-1, 1 + len(columns))


def last_step(run_dir):
    """env_steps of the last complete row of run_dir/progress.csv; 0 if none (or no file)."""
    try:
        rows = read_progress(Path(run_dir) / "progress.csv", columns=())
    except OSError:
        return 0
    return int(rows[-1, 0]) if len(rows) else 0


def read_budget(run_dir):
    """config.json's total_steps of a run, or None where it cannot be read."""
    try:
        total = read_json(Path(run_dir) / "config.json")["total_steps"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return None if isinstance(total, bool) or not isinstance(total, (int, float)) else total


def finished(last_step, budget, study=False):
    """The one rule of a finished run: its last row at its budget (config.json's
    total_steps), and, for the study's results/ (``study``), at the study's 1M steps too, so
    that a quick check of a smaller budget gives no final score there."""
    return last_step >= (max(budget or 0, STUDY_STEPS) if study else budget)


def make_run(env, setting, seed, rows, total, where="", study=False, last=LAST_EVALS):
    has_eval, has_train = ~np.isnan(rows[:, 2]), ~np.isnan(rows[:, 1])
    return Run(env, setting, seed, rows[-1, 0], not finished(rows[-1, 0], total, study),
               rows[has_eval, 0], rows[has_eval, 2], rows[has_train, 0], rows[has_train, 1],
               where, total, last_evals=last)


def load_runs(results, last=LAST_EVALS):
    """Every run under results/<env>/<setting>/seed<k>/ that has at least one evaluation;
    each one's final score (``final``) is the mean of its ``last`` evaluations."""
    runs, no_eval, short = [], [], []
    for path in sorted(Path(results).glob("*/*/seed*/progress.csv")):
        run_dir, name = path.parent, "/".join(path.parent.parts[-3:])
        try:
            seed = int(run_dir.name[len("seed"):])
            rows = read_progress(path)
        except (ValueError, OSError, UnicodeDecodeError) as e:
            warn(f"run {name}: cannot read it ({e}): skipped")
            continue
        if np.isnan(rows[:, 2]).all():
            no_eval.append(name)
            continue
        total = read_budget(run_dir)  # the budget tells a finished run from one training
        if total is None:
            warn(f"run {name} has no readable config.json: finished once it reaches the "
                 f"study's {STUDY_STEPS:,} steps")
        if total is not None and total < STUDY_STEPS:  # a quick check, say
            short.append(name)
        runs.append(make_run(run_dir.parts[-3], run_dir.parts[-2], seed, rows, total,
                             study=True, last=last))
    running = [r.name for r in runs if r.in_progress and r.name not in short]  # said once
    for names, what in ((no_eval, "have no evaluation yet, skipped"),
                        (short, (f"have a budget below the study's {STUDY_STEPS:,} steps, "
                                 "so they count as unfinished")),
                        (running, "are in progress (their 'final' values are not final)")):
        if names:
            warn(f"{len(names)} runs {what}: {', '.join(names)}")
    return runs


# Fields of config.json that say nothing of a run's setting (or that its variant says).
NOT_SETTINGS = {"seed", "total_steps", "variant", "ou_start", "ou_explore", "versions", "code",
                "checkpoint_every", "eval_seed"}


def run_dirs(paths):
    """The run directories named, or found under the folders named (in the given order)."""
    dirs = []
    for path in map(Path, paths):
        if not path.is_dir():
            raise BadInput(f"{path}: " + ("a file, not a folder" if path.exists() else
                                          "no such folder")
                           + " (pass a run directory or a folder of them)")
        if (path / "progress.csv").exists() or (path / "config.json").exists():
            dirs.append(path)
            continue
        found = sorted({p.parent for name in ("progress.csv", "config.json")
                        for p in path.rglob(name)})
        if not found:
            raise BadInput(f"{path}: no run in it (a run directory of trpo_ou.py holds "
                           "config.json and progress.csv)")
        dirs += found
    return list(dict.fromkeys(dirs))


def load_run_dirs(paths):
    """A Run per run directory of ``paths`` (run_dirs) with at least one row; its setting is
    its variant plus each config field in which the runs of its env differ."""
    configs, rows = {}, {}
    for run_dir in run_dirs(paths):
        for name in ("config.json", "progress.csv"):
            if not (run_dir / name).is_file():
                raise BadInput(f"{run_dir}: no {name} (not a run directory of trpo_ou.py?)")
        config = read_json(run_dir / "config.json")
        if not isinstance(config, dict) or not isinstance(config.get("env"), str):
            raise BadInput(f"{run_dir / 'config.json'} is damaged: no env in it")
        try:
            table = read_progress(run_dir / "progress.csv", strict=True)
        except (OSError, UnicodeDecodeError) as e:
            raise BadInput(f"{run_dir / 'progress.csv'} cannot be read ({e})") from None
        if not len(table):  # a run that has just started
            warn(f"{run_dir} has no rows yet: skipped")
            continue
        configs[run_dir], rows[run_dir] = config, table
    if not configs:
        raise BadInput(f"no run with rows yet in {', '.join(map(str, paths))}")
    runs = []
    for run_dir, config in configs.items():
        same_env = [c for c in configs.values() if c["env"] == config["env"]]
        differ = sorted({k for c in same_env for k in c if k not in NOT_SETTINGS
                         and any(d.get(k) != c.get(k) for d in same_env)})
        setting = ", ".join([str(config.get("variant", "?")),
                             *(f"{k}={config.get(k)}" for k in differ)])
        total = config.get("total_steps")
        total = total if isinstance(total, (int, float)) else math.inf
        seed = config.get("seed") if isinstance(config.get("seed"), int) else -1
        runs.append(make_run(config["env"], setting, seed, rows[run_dir], total, str(run_dir)))
    return runs


# --------------------------------------------------------------------------- outcomes, bands
def t975(df):
    """Student's t quantile t_{0.975, df}: the table, or its Cornish-Fisher expansion."""
    if df <= len(T975):
        return T975[df - 1]
    z = Z975
    terms = ((z ** 3 + z) / 4, (5 * z ** 5 + 16 * z ** 3 + 3 * z) / 96,
             (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / 384,
             (79 * z ** 9 + 776 * z ** 7 + 1482 * z ** 5 - 1920 * z ** 3 - 945 * z) / 92160)
    return z + sum(g / df ** (i + 1) for i, g in enumerate(terms))


def t_interval(values, axis=0):
    """Mean and its 95% Student-t interval, mean +- t_{0.975, n-1} s / sqrt(n), over axis."""
    values = np.asarray(values, dtype=float)
    n, mean = values.shape[axis], values.mean(axis=axis)
    if n < 2:
        return mean, mean * math.nan, mean * math.nan
    half = t975(n - 1) * values.std(axis=axis, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def final_eval(run, last):
    """Mean of the run's last `last` evaluations (deterministic policy, plain resets); NaN
    for a run without one. A loaded Run holds it as ``run.final``."""
    return run.eval_return[-last:].mean() if len(run.eval_return) else math.nan


def final_train(run, last_train=10):
    """Mean training return of the last `last_train` rows that have one; NaN if none."""
    return run.train_return[-last_train:].mean() if len(run.train_return) else math.nan


def smooth_window(n, window=5):
    """The iterations averaged in a run of ``n`` training returns: a short run keeps half
    its points."""
    return max(1, min(window, n // 2))


def smooth(steps, values):
    """Trailing mean over the last smooth_window iterations, over fewer at the start, so
    that a curve begins at the first iteration: training returns are noisy."""
    if not len(values):  # e.g. the peer, whose progress.csv may hold no training return
        return steps, values
    sums = np.concatenate([[0.0], np.cumsum(values, dtype=float)])
    end = np.arange(1, len(values) + 1)
    start = np.maximum(0, end - smooth_window(len(values)))
    return steps, (sums[end] - sums[start]) / (end - start)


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


# --------------------------------------------------------------------------- the study's groups
def group_runs(study, name):
    """The (env, setting, seed) runs, in order, of a group that experiments/groups.json
    (``study``, read) spells out: envs x settings x seeds per entry, where a name in envs or
    settings is one of its lists. experiments/reproduce.py runs these; the figures draw them."""
    def named(value, kind):
        return study[kind][value] if isinstance(value, str) else value
    return [(env, s, k) for c in study["groups"][name]["cells"] for env in named(c["envs"], "envs")
            for s in named(c["settings"], "settings") for k in c["seeds"]]


def cells_of(runs):
    """(env, setting) -> seeds, in the runs' order, of (env, setting, seed) triples."""
    out = {}
    for env, setting, seed in runs:
        out.setdefault((env, setting), []).append(seed)
    return out


def pick(runs, cells):
    """The runs that belong to the cells, in the cells' order."""
    return [r for (env, s), seeds in cells.items() for r in runs
            if r.env == env and r.setting == s and r.seed in seeds]


# --------------------------------------------------------------------------- learning curves
def plot_curves(env, runs, path, title):
    settings = ordered({r.setting for r in runs}, LABELS)
    longest = {s: max(r.last_step for r in runs if r.setting == s) for s in settings}
    short = [r.name for r in runs if r.last_step < 0.99 * longest[r.setting]]
    if short:  # a setting's band ends where its shortest run does
        warn(f"{path.name}: runs shorter than the others of their setting, its curve cut at "
             "the shortest: " + ", ".join(short))
    for s in settings:  # n counts seeds: runs of one seed are one sample, said so
        seeds = [r.seed for r in runs if r.setting == s]
        if shared := sorted({k for k in seeds if seeds.count(k) > 1}):
            warn(f"{Path(path or '').name or 'the figure'}: {len(seeds)} runs of {label(s)} "
                 f"share seed {seeds_text(shared)}: the same seed gives the same run, so its "
                 "band is no spread over seeds")
    windows = [smooth_window(len(r.train_return)) for r in runs if len(r.train_return)] or [5]
    low, high = min(windows), max(windows)  # the title says what was averaged: "2-5", say
    span = f"{low}" if low == high else f"{low}-{high}"
    plt = pyplot()
    from matplotlib.ticker import EngFormatter
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), sharex=True)
    panels = [("evaluation return (mean action, plain resets)",
               lambda r: (r.eval_steps, r.eval_return)),
              ("training return" + ("" if span == "1" else f" (smoothed, {span} iterations)"),
               lambda r: smooth(r.train_steps, r.train_return))]
    others = iter(plt.get_cmap("tab10").colors[4:] * 4)  # colours for settings not in COLORS
    colors = {s: COLORS.get(s) or next(others) for s in settings}
    for ax, (panel, curve_of) in zip(axes, panels):
        for s in settings:
            pairs = [(r.seed, curve_of(r)) for r in runs if r.setting == s]
            pairs = [(k, c) for k, c in pairs if len(c[0])]  # e.g. no training return logged
            curves, seeds = [c for _, c in pairs], {k for k, _ in pairs}
            n = (f"n={len(curves)}" if len(seeds) == len(curves) else
                 f"{len(curves)} runs of {len(seeds)} seed{'s' * (len(seeds) > 1)}")
            if not curves:
                ax.plot([], [], color=colors[s], label=f"{label(s)}: not logged")
                continue
            grid, mean, low, high = band(curves)
            ax.plot(grid, mean, color=colors[s], label=f"{label(s)} ({n})",
                    marker="o" if len(grid) == 1 else None)
            ax.fill_between(grid, low, high, color=colors[s], alpha=0.25, linewidth=0)
        ax.set(title=panel, xlabel="simulator steps (agent + warm-up)", ylabel="return")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left", fontsize="small")
    fig.suptitle(f"{title}\nmean over seeds (n in the legends), 95% Student-t band")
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
        fig, (top, bottom) = pyplot().subplots(2, 1, figsize=(7, 5.5), sharex=True)
        top.plot(force, linewidth=0.6)
        top.set(title=title, ylabel="noise (force)", ylim=(-force_lim, force_lim))
        bottom.plot(positions[name], linewidth=1.2)
        bottom.text(0.02, 0.92, f"largest |position|: {np.abs(positions[name]).max():.1f}",
                    transform=bottom.transAxes)
        bottom.set(xlabel="time step", ylabel="position of the body", ylim=(-pos_lim, pos_lim))
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
        save(fig, Path(figures) / name)
    plot_colored_noise(Path(figures) / "colored_noise.png", steps, theta, dt)


COLOURS = [(0.0, "white (beta 0)", "tab:gray"), (0.5, "beta 0.5", "tab:green"),
           (1.0, "pink (beta 1)", "tab:pink"), (2.0, "red (beta 2)", "tab:red")]


def plot_colored_noise(path, steps=1000, theta=0.15, dt=0.01, seed=5, spectra=200):
    """Figures 2-3's argument for each colour: one path of white, beta 0.5, pink and red
    noise (ou_noise.powerlaw_noise: the same seed, so the same random coefficients under
    each spectrum) and of the OU at the paper's theta and dt, all of std 1 (the OU started
    in its stationary law); the body each pushes (push_body); and the spectra, averaged
    periodograms of ``spectra`` paths."""
    rng = lambda: np.random.default_rng(seed)
    ou = OUNoise(spectra, theta=theta, sigma=math.sqrt(2 * theta), dt=dt, x0="stationary",
                 rng=seed)
    ou_paths = np.array([ou.sample() for _ in range(steps)]).T  # (spectra, steps)
    noises = [(label, colour, powerlaw_noise(beta, (spectra, steps), rng()))
              for beta, label, colour in COLOURS]
    noises.append((f"OU (theta {theta}, dt {dt})", "tab:blue", ou_paths))
    fig = pyplot().figure(figsize=(12, 7.5))
    grid = fig.add_gridspec(len(noises), 2, width_ratios=(1.6, 1))
    lim = max(np.abs(x[0]).max() for _, _, x in noises) * 1.05
    for i, (name, colour, x) in enumerate(noises):
        ax = fig.add_subplot(grid[i, 0])
        ax.plot(x[0], color=colour, linewidth=0.6)
        ax.set(ylim=(-lim, lim), ylabel="noise")
        ax.text(0.01, 0.85, f"{name}: std {x.std():.2f}, lag-1 correlation "
                f"{(x[:, 1:] * x[:, :-1]).mean() / x.var():.2f}", transform=ax.transAxes,
                fontsize=8)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.set_title("one path of each, std 1 (the same seed for the four colours)")
        if i < len(noises) - 1:
            ax.tick_params(labelbottom=False)
    ax.set_xlabel("time step")
    pushed, spectrum = fig.add_subplot(grid[:2, 1]), fig.add_subplot(grid[2:, 1])
    freqs = np.fft.rfftfreq(steps)[1:]
    for name, colour, x in noises:
        pushed.plot(push_body(x[0][:, None], dt)[:, 0], color=colour, linewidth=1.2)
        power = (np.abs(np.fft.rfft(x, axis=-1)) ** 2).mean(0)[1:] / steps
        spectrum.loglog(freqs, power, color=colour, linewidth=1, label=name)
    pushed.set(title="the body each path pushes (Figures 2-3)", xlabel="time step",
               ylabel="position")
    spectrum.set(title=f"power spectrum, mean of {spectra} paths", xlabel="frequency "
                 "(cycles per step)", ylabel="power")
    spectrum.legend(fontsize=7)
    for ax in (pushed, spectrum):
        ax.grid(alpha=0.3)
    save(fig, path)


# --------------------------------------------------------------------------- main
def main(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  python plot.py runs/Walker2d-v5_trpo_seed0_* "
               "runs/Walker2d-v5_trpo_ou_seed0_*\n  python plot.py runs      "
               "# every run under runs/, into runs/figures/\n  python plot.py           "
               "# the paper's figures, results/ into figures/")
    p.add_argument("runs", nargs="*", metavar="RUN_DIR", help="run directories of trpo_ou.py "
                   "(config.json + progress.csv), or folders of them; none: the paper's "
                   "figures from the study's runs")
    p.add_argument("--results", help="the study's folder of <env>/<setting>/seed<k>/ "
                   "(default: results; not with RUN_DIR)")
    p.add_argument("--figures", "--out", help="output folder (default: figures/ for the "
                   "paper's; for RUN_DIRs, a figures folder beside the run directories)")
    p.error = lambda message: sys.exit(f"plot.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    if args.runs and args.results:
        p.error("RUN_DIR and --results do not go together: --results is the study's folder")
    if args.figures is not None and not args.figures.strip():
        p.error("--figures: an empty path")
    drawing("plot.py", args.figures, lambda: draw_runs(args.runs, args.figures) if args.runs
            else draw_paper(Path(args.results or "results"), Path(args.figures or "figures")))


def drawing(script, figures, draw):
    """Run ``draw()`` as a command's whole work: a bad input or an OS error (a full disk) is
    one line and exit 1, a stop signal one line and 128 + its number; every file written is
    whole (write_file), the others as they were."""
    stop = []

    def on_signal(signum, frame):  # SIGINT or SIGTERM: one line, exit 128 + its number
        stop.append(signum)
        raise KeyboardInterrupt
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        draw()
    except OSError as e:  # a folder that cannot be written, a full disk: the old files stay
        sys.exit(f"{script}: error: {e.strerror or e}: {e.filename or figures}")
    except BadInput as e:
        sys.exit(f"{script}: error: {e}")
    except KeyboardInterrupt:
        print(f"{script}: interrupted; every file it wrote is whole, the others as they were",
              file=sys.stderr)
        raise SystemExit(128 + (stop[0] if stop else signal.SIGINT)) from None
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def out_folder(figures, make=True):
    figures = Path(figures)
    if figures.exists() and not figures.is_dir():
        raise BadInput(f"--figures {figures} is not a folder")
    if make:
        figures.mkdir(parents=True, exist_ok=True)
    return figures


def draw_runs(paths, figures=None):
    """The learning curves of the runs in ``paths``, a figure per env (load_run_dirs)."""
    runs = load_run_dirs(paths)  # all read before any figure is written
    if figures is None:  # beside the run directories: runs/figures/ for runs/A and runs/B
        figures = Path(os.path.commonpath([Path(r.where).resolve().parent for r in runs]),
                       "figures")
    figures = out_folder(figures)
    envs = ordered({r.env for r in runs}, PAPER_FIGURES)
    if len(envs) > 1:
        warn(f"the runs are of {len(envs)} envs ({', '.join(envs)}): one figure per env")
    for env in envs:
        rs = [r for r in runs if r.env == env]
        n, k = len(rs), len({r.setting for r in rs})
        plot_curves(env, rs, figures / f"curves_{env}.png",
                    f"{env}: {n} run{'s' * (n > 1)} of {k} setting{'s' * (k > 1)}")


def draw_paper(results, figures, runs=None):
    """Figures 2 and 3 (and colored_noise.png), and 6 and 7 from the runs under results/
    (``runs``: load_runs(results), where the caller has them)."""
    if runs is None:
        if not results.is_dir():
            raise BadInput(f"--results {results} is not a folder")
        out_folder(figures, make=False)  # checked before the runs are read: a typo is quick
        runs = load_runs(results)
        if not runs:  # before any figure is written: figures/ keeps what it has
            raise BadInput(f"no run with evaluations under {results}/<env>/<setting>/"
                           "seed<k>/progress.csv; train some first (python "
                           "experiments/reproduce.py), or pass your run directories (python "
                           "plot.py RUN_DIR ...)")
    figures = out_folder(figures)
    plot_noise_figures(figures)  # needs no results
    study = read_json(STUDY / "groups.json")  # the paper's groups and the peer's, as data
    cells = cells_of(group_runs(study, "paper") + group_runs(study, "peer"))
    for env, name in PAPER_FIGURES.items():
        paper = pick([r for r in runs if r.env == env], cells)
        if paper:
            plot_curves(env, paper, figures / name, f"{env}: TRPO with and without the OU "
                        f"strategy (the paper's Figure {6 if env == 'Walker2d-v5' else 7})")
        else:
            warn(f"no paper runs for {env}: {name} not drawn")


if __name__ == "__main__":
    main()
