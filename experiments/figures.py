"""The study's figures, beyond the paper's: drawn from results/ into figures/ with plot.py's
helpers (plot.py draws Figures 2-3 and 6-7 and a user's runs; this file, which knows the
study's cells, draws the rest and calls plot.py for those):

    python experiments/figures.py [--results results] [--figures figures] [--last 3]

It writes plot.py's fig2_gaussian_noise.png, fig3_ou_noise.png, colored_noise.png,
fig6_walker2d.png and fig7_humanoid.png, then ablation_<env>.png, sensitivity_Walker2d-v5.png,
confirmation[_final]_<env>.png, curves_<env>.png of the suite's other tasks,
suite_curves.png, suite_profile.png, suite_ou_final.png, replication_Walker2d-v5.png,
colored_noise_final.png (experiments/colored_noise.py's) and start_states.png. The tables
and tests are experiments/report.py's, which imports the scores and cells here. Every file
is written whole or not at all.
"""

import signal

if __name__ == "__main__":  # Ctrl-C while matplotlib imports ends it (130), no traceback
    signal.signal(signal.SIGINT, signal.SIG_DFL)

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = str(ROOT)
from experiments import reproduce
from plot import (
    COLORS,
    LAST_EVALS,
    PAPER_FIGURES,
    PEER,
    V2,
    WALKS,
    BadInput,
    band,
    cells_of,
    draw_paper,
    drawing,
    final_train,
    label,
    load_runs,
    ordered,
    out_folder,
    pick,
    plot_curves,
    pyplot,
    read_json,
    save,
    seeds_text,
    t_interval,
    warn,
)

# The study's groups that the figures draw, from experiments/reproduce.py itself.
SUITE, SCREEN = reproduce.SUITE, reproduce.SCREEN
PAPER = cells_of(reproduce.group("paper"))
ABLATION = cells_of(reproduce.group("ablation"))
SCREEN_CELLS = cells_of(reproduce.group("screen"))
SUITE_CELLS = {c: k for name in ("paper", "suite-v1", "peer", "suite-peer", "suite")
               for c, k in cells_of(reproduce.group(name)).items()}
SUITE_SIDES = (("trpo_v2", "ours (v2)"), ("trpo", "ours (v1)"), (PEER, "peer"))


# The seeds the aggregate and the profile take of each, the same number on every env (the
# suite table shows v1 on its own cells' seeds: Walker2d-v5's paper group has 10).
AGGREGATE_SEEDS = {"trpo": range(3), "trpo_v2": range(3, 8), PEER: range(3)}


RANDOM_SCORES = ROOT / "results" / "random_scores.json"


def replication_runs(runs, path=None):
    """(the declaration of experiments/replication.json, (baseline, setting), side -> its
    finished runs, complete: whether every declared run of both sides has finished)."""
    decl = reproduce.read_declaration(path or reproduce.REPLICATION)
    sides = (decl["baseline"], decl["setting"])
    runs = reproduce.finished_as_declared(runs)  # a run still going has no final score
    finished = {s: pick(runs, {(decl["env"], s): decl["seeds"]}) for s in sides}
    return decl, sides, finished, all(len(v) == len(decl["seeds"]) for v in finished.values())


def suite_ou_finals(runs, decl):
    """{(env, setting): final evals of the finished runs} of experiments/suite_ou.json's
    cells, and whether every declared run has finished."""
    finished = reproduce.finished_as_declared(runs)
    finals = {(env, s): [r.final
                         for r in pick(finished, {(env, s + V2): decl["seeds"]})]
              for env in decl["envs"] for s in [decl["baseline"], *decl["settings"]]}
    return finals, all(len(v) == len(decl["seeds"]) for v in finals.values())


def normalised_scores(runs, settings, random_path=None):
    """{setting: {env: (final eval - random) / (the peer's mean final eval there - random)}}
    over the suite's envs where the peer and every one of ``settings`` have finished runs
    (AGGREGATE_SEEDS): a uniform-random policy scores 0 and the peer 1, whatever the sign of
    the env's returns (Agarwal et al.'s min-max; ``random`` from experiments/random_scores.py).
    An env where the peer is no better than random has no such scale and is left out."""
    random = read_json(random_path or RANDOM_SCORES)["scores"]
    chosen = {cell: [k for k in seeds if k in AGGREGATE_SEEDS.get(cell[1], seeds)]
              for cell, seeds in SUITE_CELLS.items()}
    by = {(env, s): [r.final for r in pick(runs, {(env, s): chosen.get((env, s), [])})]
          for env in SUITE for s in (*settings, PEER)}
    envs = [env for env in SUITE if all(by[env, s] for s in (*settings, PEER))]
    for env in [env for env in envs if np.mean(by[env, PEER]) <= random[env]]:
        warn(f"{env}: the peer's mean is no better than random, so it has no normalised scores")
        envs.remove(env)
    return {s: {env: (np.array(by[env, s]) - random[env])
                / (np.mean(by[env, PEER]) - random[env]) for env in envs}
            for s in settings}


SCREEN_PARTS = [("references", ["trpo", "trpo_ou_start", "trpo_ou_explore"]),
                ("start states (part 1)", [s for s in SCREEN if s.startswith("start_")]),
                ("exploration (part 2)", [s for s in SCREEN if s.startswith("explore_")]),
                ("policy noise rho", [s for s in SCREEN if s.startswith("rho")])]


def plot_strips(runs, path, parts, title):
    """A dot per seed and the mean with its t-interval, per setting, grouped in parts
    [(part name, [setting, ...]), ...]; settings without runs are left out."""
    by_setting = {}
    for r in runs:
        by_setting.setdefault(r.setting, []).append(r)
    part_color = dict(zip([p for p, _ in parts], ["black", "tab:orange", "tab:green",
                                                   "tab:purple"]))  # the same with runs missing
    columns = [(part, s) for part, names in parts for s in names if s in by_setting]
    starts = [x for x, (part, _) in enumerate(columns) if x == 0 or columns[x - 1][0] != part]
    fig, axes = pyplot().subplots(2, 1, figsize=(max(7.0, 0.7 * len(columns) + 2), 8.5),
                                  sharex=True)
    last = runs[0].last_evals if runs else LAST_EVALS  # what each run's final averages
    metrics = [(f"final evaluation return\n(last {last} evals, plain resets)",
                lambda r: r.final),
               ("final training return\n(last 10 iterations)", final_train)]
    cut = False
    for ax, (ylabel, metric) in zip(axes, metrics):
        shown, reach = [], []
        for x, (part, s) in enumerate(columns):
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
        for x in starts[1:]:  # a line between two parts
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
    for x in starts:  # part names above the top panel
        axes[0].text(x - 0.4, 1.02, columns[x][0], transform=axes[0].get_xaxis_transform(),
                     fontsize="small", color=part_color[columns[x][0]])
    running = {s: sum(r.in_progress for r in by_setting[s]) for _, s in columns}
    labels = [f"{label(s)} (n={len(by_setting[s])}"
              + (f", {running[s]} running)" if running[s] else ")") for _, s in columns]
    axes[1].set_xticks(range(len(columns)), labels, rotation=40, ha="right", fontsize="small")
    fig.suptitle(f"{title}\ndots: seeds; diamonds: mean with 95% Student-t interval"
                 + (" (cut at the axes)" if cut else ""))
    save(fig, path)


def plot_suite(runs, figures):
    """The suite's figures: learning curves, one panel per env (ours at v2 and v1, and the
    peer), and the performance profile of peer-normalised final scores (Agarwal et al.)."""
    from matplotlib.ticker import EngFormatter
    fig, axes = pyplot().subplots(3, 3, figsize=(14, 11))
    for ax, env in zip(axes.flat, SUITE):
        for s, name in SUITE_SIDES:
            rs = pick(runs, {(env, s): SUITE_CELLS.get((env, s), [])})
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
    save(fig, figures / "suite_curves.png")
    scores = {s: normalised_scores(runs, [s])[s] for s, _ in SUITE_SIDES[:2]}
    if not any(scores.values()):
        warn("no env has finished runs of ours and the peer: suite_profile.png not drawn")
        return
    pooled = {s: np.concatenate(list(v.values())) for s, v in scores.items() if v}
    taus = np.linspace(0, max(2.0, *(v.max() for v in pooled.values())), 201)
    fig, ax = pyplot().subplots(figsize=(6, 4.2))
    for (s, name), v in ((side, pooled[side[0]]) for side in SUITE_SIDES if side[0] in pooled):
        ax.plot(taus, [(v > t).mean() for t in taus], color=COLORS[s],
                label=f"{name}, {len(v)} runs on {len(scores[s])} envs")
    ax.set(xlabel="normalised final eval, 0 random, 1 the peer's mean on the env (tau)",
           ylabel="fraction of runs with a score > tau",
           title="Performance profile (Agarwal et al. 2021)")
    ax.axvline(1.0, color="0.5", linewidth=0.8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    save(fig, figures / "suite_profile.png")


def seed_strip(ax, title, columns, names, colours):
    """One panel of a declared family's per-seed strip: a column per arm, each [(seed, final
    eval), ...], drawn as its mean with its 95% t-interval (in its colour) and a grey dot
    per seed, a line joining a seed's dots across the columns."""
    by_seed = {}
    for x, (column, colour) in enumerate(zip(columns, colours)):
        for seed, value in column:
            by_seed.setdefault(seed, {})[x] = value
        if column:
            mean, low, high = t_interval([value for _, value in column])
            err = None if math.isnan(low) else [[mean - low], [high - mean]]
            ax.errorbar(x + 0.18, mean, yerr=err, fmt="D", ms=5, capsize=3, zorder=4,
                        color=colour)
    for points in by_seed.values():
        xs = sorted(points)
        ax.plot(xs, [points[x] for x in xs], color="0.6", linewidth=0.7, marker="o", ms=4,
                zorder=3)
    ax.set_xticks(range(len(columns)), [f"{name}\n(n={len(column)})"
                                        for name, column in zip(names, columns)],
                  fontsize="small")
    ax.set(title=title, ylabel="final eval return")
    ax.grid(axis="y", alpha=0.3)


def plot_suite_ou(runs, path, decl_path=None):
    """The declared comparisons' final eval per seed, once all have finished: a panel per
    env, TRPO, --ou and the repair at v2 side by side, a dot per seed (a line joins a seed's
    three) and the mean with its 95% t-interval."""
    decl = reproduce.read_declaration(decl_path or reproduce.SUITE_OU)
    if not suite_ou_finals(runs, decl)[1]:  # as the report: nothing before every run is in
        warn(f"not every run of experiments/suite_ou.json has finished: {path.name} not drawn")
        return
    sides = [decl["baseline"], *decl["settings"]]
    fig, axes = pyplot().subplots(2, 3, figsize=(13, 7.5), squeeze=False)
    finished = reproduce.finished_as_declared(runs)
    for ax, env in zip(axes.flat, decl["envs"]):
        columns = [[(r.seed, r.final) for r in pick(finished, {(env, side + V2): decl["seeds"]})]
                   for side in sides]
        seed_strip(ax, env, columns, [label(s) for s in sides], [COLORS[s + V2] for s in sides])
    fig.suptitle("The OU strategy at the v2 defaults: final eval return per seed (a line per "
                 "seed), mean and 95% t-interval")
    save(fig, path)


def plot_replication(runs, path, decl_path=None):
    """The pre-declared replication's final eval per seed, once all its runs are in (as its
    table: nothing shown before)."""
    decl, sides, finished, complete = replication_runs(runs, decl_path)
    if not complete:
        warn(f"not every run of experiments/replication.json has finished: {path.name} not drawn")
        return
    plot_strips(finished[sides[0]] + finished[sides[1]], path,
                [("baseline", [sides[0]]), ("declared setting", [sides[1]])],
                f"{decl['env']}: the pre-declared replication, seeds "
                f"{seeds_text(decl['seeds'])}")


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
    fig, axes = pyplot().subplots(len(envs), 2, figsize=(11, 0.45 * len(rows) + 1.8 * len(envs)),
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
    save(fig, path)


# --------------------------------------------------------------------------- drawing them all
def draw_study(results, figures, last):
    """Every figure of the study from results/: plot.py's (draw_paper), then the cells here."""
    if not results.is_dir():
        raise BadInput(f"--results {results} is not a folder")
    out_folder(figures, make=False)  # checked before the runs are read: a typo is quick
    runs = load_runs(results, last)  # each run's final score: its last `last` evaluations
    starts = results / "start_states.csv"
    start_rows = read_start_states(starts) if starts.exists() else None
    if not runs:  # before any figure is written: figures/ keeps what it has
        raise BadInput(f"no run with evaluations under {results}/<env>/<setting>/seed<k>/"
                       "progress.csv; train some first (python experiments/reproduce.py)")
    conf = reproduce.load_confirmation()
    conf_cells, chosen = cells_of(reproduce.confirm()), list((conf or {}).get("settings", {}))
    figures = out_folder(figures)
    draw_paper(results, figures, runs)
    for env in ordered({r.env for r in runs}, PAPER_FIGURES):
        env_runs = [r for r in runs if r.env == env]
        if pick(env_runs, ABLATION):
            plot_curves(env, pick(env_runs, {**PAPER, **ABLATION}),
                        figures / f"ablation_{env}.png", f"{env}: each part of the OU strategy "
                        "alone, against TRPO and the whole strategy")
        if pick(env_runs, SCREEN_CELLS):
            plot_strips(pick(env_runs, {**{c: k for c, k in PAPER.items() if c[1] == "trpo"},
                                        **ABLATION, **SCREEN_CELLS}),
                        figures / f"sensitivity_{env}.png", SCREEN_PARTS,
                        f"{env}: sensitivity of each part of the OU strategy")
        conf_runs = pick(env_runs, conf_cells)
        if any(r.setting in chosen for r in conf_runs):  # not TRPO alone
            plot_curves(env, conf_runs, figures / f"confirmation_{env}.png",
                        f"{env}: confirmation settings against TRPO, fresh seeds")
            seeds = seeds_text({k for (e, _), ks in conf_cells.items() if e == env for k in ks})
            plot_strips(conf_runs, figures / f"confirmation_final_{env}.png",
                        [("reference", ["trpo"]), ("chosen by the screening", chosen)],
                        f"{env}: confirmation, final returns (seeds {seeds})")
        if env not in PAPER_FIGURES:  # the suite's tasks, and any other env trained
            plot_curves(env, env_runs, figures / f"curves_{env}.png", env)
    if not any(pick(runs, SCREEN_CELLS)):
        warn("no screening runs yet: sensitivity_<env>.png not drawn")
    plot_suite([r for r in runs if not r.in_progress], figures)
    plot_suite_ou(runs, figures / "suite_ou_final.png")  # each scored as declared
    plot_replication(runs, figures / "replication_Walker2d-v5.png")
    # imported here: colored_noise.py imports seed_strip from this file
    from experiments.colored_noise import draw_figure
    if not draw_figure(runs, figures / "colored_noise_final.png"):
        warn("not every run of experiments/colored_noise.json has finished: "
             "colored_noise_final.png not drawn")
    if start_rows:
        plot_start_states(start_rows, figures / "start_states.png")
    else:
        warn(f"{starts} is absent: start_states.png not drawn")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default="results", help="the study's folder of "
                   "<env>/<setting>/seed<k>/ (default: results)")
    p.add_argument("--figures", default="figures", help="output folder (default: figures)")
    p.add_argument("--last", type=int, default=3,
                   help="evaluations averaged as a run's final return")
    p.error = lambda message: sys.exit(f"figures.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    if args.last < 1:
        p.error("--last must be at least 1")
    if not args.figures.strip():
        p.error("--figures: an empty path")
    drawing("figures.py", args.figures,
            lambda: draw_study(Path(args.results), Path(args.figures), args.last))


if __name__ == "__main__":
    main()
