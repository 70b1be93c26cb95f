"""The suite's docs blocks: TRPO on the MuJoCo suite against the peer and the published numbers
(experiments/published.json), the aggregate, the Swimmer-v5 diagnostic, the defaults' rule
and table, and the runtimes. experiments/report.py --docs writes them (its docs_blocks)."""

import dataclasses
import math
from pathlib import Path

import numpy as np
from scipy import stats

from experiments import reproduce
from experiments.figures import (
    SUITE_CELLS,
    SUITE_SIDES,
    normalised_scores,
)
from experiments.tables import (
    flags_text,
    fmt_ci,
    fmt_diff,
    fmt_interval,
    table,
)
from plot import (
    PAPER_FIGURES,
    band,
    cells_of,
    label,
    ordered,
    pick,
    read_json,
    read_progress,
    seeds_text,
)

PUBLISHED = read_json(Path(__file__).resolve().parent / "published.json")


def finals_text(rs):
    """Final eval: 'mean [95% t-CI]', median and n of the runs, or 'not run yet'."""
    if not rs:
        return ["not run yet", "", "0"]
    final = [r.final for r in rs]
    return [fmt_ci(final), f"{np.median(final):.0f}", str(len(rs))]


def best_mean_eval(rs):
    """Tianshou's metric: the maximum over training of the seed-mean evaluation curve."""
    if not rs:
        return ""
    _, mean, _, _ = band([(r.eval_steps, r.eval_return) for r in rs])
    return f"{mean.max():.0f}"


def suite_block(runs):
    cells, rows = SUITE_CELLS, []
    for env in reproduce.SUITE:
        side = {s: pick(runs, {(env, s): cells.get((env, s), [])}) for s, _ in SUITE_SIDES}
        v2, v1, peer = (side[s] for s, _ in SUITE_SIDES)
        finals = {s: [r.final for r in rs] for s, rs in side.items()}
        minus = {s: fmt_diff(finals[s], finals["trpo_v2"]) if finals[s] and v2 else ("", "")
                 for s in side if s != "trpo_v2"}  # v2 minus each other side, once both ran
        ci_and_n = [0, 2]  # v1 and the peer: no median column
        rows.append([env, *finals_text(v2), *(finals_text(v1)[i] for i in ci_and_n),
                     *minus["trpo"], *(finals_text(peer)[i] for i in ci_and_n),
                     *minus[reproduce.PEER],
                     " / ".join(best_mean_eval(rs) or "-" for rs in side.values()),
                     PUBLISHED["tianshou"]["scores"][env], PUBLISHED["baselines"]["scores"].get(env, "")])
    return table(["env", "ours (v2): final eval [95% t-CI]", "median", "seeds",
                  "ours (v1): final eval [95% t-CI]", "seeds",
                  "v2 - v1 [Welch 95% CI]", "p (Welch, unadjusted)",
                  "peer sb3-contrib: final eval [95% t-CI]", "seeds",
                  "v2 - peer [Welch 95% CI]", "p (Welch, unadjusted)",
                  "max of the seed-mean eval curve: v2 / v1 / peer",
                  ("Tianshou TRPO (v3 envs): max over training of the 10-seed mean eval, "
                   "+- std over seeds"), ("OpenAI Baselines TRPO (v1 or v2 envs), read off "
                  "its plots at 1M steps")], rows)


def suite_short_block(runs):
    """The README's short suite table: ours at v2 and the peer, final eval [95% t-CI] (the
    max of the seed-mean eval curve), and Tianshou's published TRPO."""
    rows = []
    for env in reproduce.SUITE:
        sides = [pick(runs, {(env, s): SUITE_CELLS.get((env, s), [])})
                 for s in ("trpo_v2", reproduce.PEER)]
        rows.append([env, *(f"{finals_text(rs)[0]} ({best_mean_eval(rs) or '-'})"
                            for rs in sides), PUBLISHED["tianshou"]["scores"][env]])
    return table(["env", "ours (v2)", "the peer", "Tianshou TRPO (max, +- std over seeds)"], rows)


def swimmer_gamma_block(runs):
    """The diagnostic of the peer's Swimmer-v5 lead (group swimmer-gamma): TRPO at v2 with the
    peer's gamma 0.9999 beside TRPO at v2 (0.99) on the same seeds, and the peer; each against
    ours at 0.99 (Welch, unadjusted), once every run of the diagnostic has finished."""
    env, ours = "Swimmer-v5", "trpo" + reproduce.V2
    cells = {**{c: k for c, k in cells_of(reproduce.group("suite")).items() if c == (env, ours)},
             **cells_of(reproduce.group("swimmer-gamma")),
             **{c: k for c, k in cells_of(reproduce.group("suite-peer")).items() if c[0] == env}}
    finals = {s: [r.final for r in pick(runs, {(e, s): k})]
              for (e, s), k in cells.items()}
    wanted = {s: len(k) for (_, s), k in cells.items()}
    if any(len(finals[s]) < n for s, n in wanted.items()):
        return table(["setting", "runs finished"],
                     [[label(s), f"{len(finals[s])} of {n}"] for s, n in wanted.items()]) + [
            "", "The comparison is shown once every run has finished."]
    peer = reproduce.PEER
    rows = [[label(s), flags_text(s) or "(the v2 defaults)", seeds_text(k),
             fmt_ci(finals[s]), ", ".join(f"{v:.0f}" for v in finals[s]),
             *(fmt_diff(finals[ours], finals[s]) if s != ours else ("", "")),
             *(fmt_diff(finals[peer], finals[s]) if s != peer else ("", ""))]
            for (_, s), k in cells.items()]
    return table([env, "flags", "seeds", "final eval [95% t-CI]", "per seed",
                  f"minus {label(ours)} [Welch 95% CI]", "p", "minus the peer [Welch 95% CI]",
                  "p"], rows)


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


def aggregate_block(runs):
    """The IQM of peer-normalised final scores, v2 and v1, each over the envs where it and
    the peer have finished runs, with its stratified-bootstrap interval."""
    rows = []
    for setting, name in SUITE_SIDES[:2]:
        scores = normalised_scores(runs, [setting])[setting]
        if scores:
            point, low, high = iqm_interval(scores)
            rows.append([name.split()[1].strip("()"), ", ".join(scores),
                         sum(len(v) for v in scores.values()),
                         fmt_interval(point, low, high, ".2f")])
    if not rows:
        return ["No env has finished runs of both ours and the peer yet."]
    return table(["defaults", "envs", "runs",
                  ("IQM of (final eval - random) / (peer mean - random) [95% stratified "
                  "bootstrap CI]")], rows)


def defaults_block(runs, path=None):
    # choose_defaults.py imports trpo_ou.py (torch): only here
    from experiments.choose_defaults import defaults_rule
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
                     PUBLISHED["elsewhere"]["settings"].get(key, "")])
    return table(["setting", f"default ({name})", "v1 (the study)",
                  "why it changed", "in the best implementations"], rows)


def progress_column(results, run, name):
    """One column of a run's progress.csv as floats (NaN where empty)."""
    path = Path(results) / run.env / run.setting / f"seed{run.seed}" / "progress.csv"
    return read_progress(path, columns=(name,))[:, 1]


def span(values, spec):
    """'lo-hi' of the values as formatted, or the one value when both read the same."""
    lo, hi = format(min(values), spec), format(max(values), spec)
    return lo if lo == hi else f"{lo}-{hi}"


def runtime_block(runs, results):
    """Training wall-clock of the finished runs of plain TRPO, from progress.csv's time_s."""
    rows = []
    for env in ordered({r.env for r in runs}, PAPER_FIGURES):
        rs = [r for r in runs if r.env == env and r.setting == "trpo"]
        if rs:
            minutes = np.array([progress_column(results, r, "time_s")[-1] for r in rs]) / 60
            rows.append([env, len(rs), f"{np.median(minutes):.1f}", span(minutes, ".1f")])
    return table(["env", "TRPO runs (v1)", "minutes to 1M steps, median", "min-max"], rows)
