"""The report of the study: the results table, the tables of README.md and docs/*.md, and
results/PROVENANCE.md, from the runs under results/ (experiments/reproduce.py writes them).

* ``figures/results_table.md`` (also printed): per group of runs, every setting found under
  results/, with the final evaluation return (mean, 95% t-interval, median, seeds above
  1,000), the area under the evaluation curve, the final training return, and the difference
  from TRPO (Welch interval and p-value; Holm-adjusted for the confirmation's comparisons,
  and for the suite's 12 pre-declared ones in their own table).
* ``--docs``: the blocks of README.md and docs/*.md between ``<!-- BEGIN name -->`` and
  ``<!-- END name -->``, wherever they sit, and results/PROVENANCE.md (the code commit of
  each cell's runs), from the finished runs only; experiments/test_report.py fails when a
  committed block differs from what this writes. The numbers other projects published, and
  their settings, come from experiments/published.json, which cites each source.

Statistics are over seeds (3 to 30): Student-t intervals (plot.t_interval), Welch's t-test
(scipy.stats.ttest_ind), Holm's correction; the suite's aggregate is an interquartile mean
with a stratified bootstrap (scipy.stats.bootstrap), after Agarwal et al. (2021). The figures
are experiments/figures.py's (with plot.py's helpers); plot.py never imports experiments/.

    python experiments/report.py [--results results] [--out figures/results_table.md]
    python experiments/report.py --docs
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
from pathlib import Path

import numpy as np
from scipy import stats

if not __package__:  # run by path (python experiments/report.py): import from the checkout
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
from experiments import reproduce
from experiments.figures import (
    SUITE_CELLS,
    SUITE_SIDES,
    cells_of,
    normalised_scores,
    replication_runs,
    suite_ou_finals,
)
from experiments.provenance import provenance_md
from experiments.stats import auc, holm, verdict, welch, welch_holm
from experiments.tables import (
    flags_of_any,
    flags_text,
    fmt_ci,
    fmt_diff,
    fmt_interval,
    fmt_p,
    progress_table,
    table,
)
from ou_noise import OUNoise
from plot import (
    LABELS,
    PAPER,
    PAPER_FIGURES,
    WALKS,
    BadInput,
    band,
    final_eval,
    final_train,
    label,
    load_runs,
    ordered,
    pick,
    seeds_text,
    warn,
    write_file,
)

PUBLISHED = json.loads((Path(__file__).resolve().parent / "published.json").read_text())


# --------------------------------------------------------------------------- statistics
def mean_eval_return(run):
    """Area under the eval curve over its steps span: the mean return over the run."""
    return auc(run.eval_steps, run.eval_return)


# --------------------------------------------------------------------------- groups of runs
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




# --------------------------------------------------------------------------- tables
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
        lines.append(f"| {env} | {label(a)} - {label(b)} | {na} of {size_a} vs {nb} of {size_b} "
                     f"| {fmt_interval(diff, low, high)} | {fmt_p(p)} | {fmt_p(p_holm)} |")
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



# --------------------------------------------------------------------------- docs blocks
# The tables of README.md and docs/*.md are blocks between "<!-- BEGIN name -->" and
# "<!-- END name -->", written here from the committed results (finished runs only, so a
# tree with live runs and a clean clone agree), so no number in them is typed by hand.
BLOCK = re.compile(r"(<!-- BEGIN (\S+) -->\n)(.*?)(<!-- END \2 -->)", re.DOTALL)
DOC_FILES = ["README.md", "docs/*.md"]
DRAWS_SETTINGS = ["trpo_ou", "trpo_ou_start", "trpo_ou_explore", "start_p0.25", "start_p0.5",
                  "rho0.5", "both_start_p0.25_explore"]  # Humanoid-v5, seeds 0-4 each
MARKS = (300_000, 700_000, 1_000_000)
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


def suite_block(runs, last):
    cells, rows = SUITE_CELLS, []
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


def suite_short_block(runs, last):
    """The README's short suite table: ours at v2 and the peer, final eval [95% t-CI] (the
    max of the seed-mean eval curve), and Tianshou's published TRPO."""
    rows = []
    for env in reproduce.SUITE:
        sides = [pick(runs, {(env, s): SUITE_CELLS.get((env, s), [])})
                 for s in ("trpo_v2", reproduce.PEER)]
        rows.append([env, *(f"{finals_text(rs, last)[0]} ({best_mean_eval(rs) or '-'})"
                            for rs in sides), PUBLISHED["tianshou"]["scores"][env]])
    return table(["env", "ours (v2)", "the peer", "Tianshou TRPO (max, +- std over seeds)"], rows)


def replication_block(runs, path=None):
    """The pre-declared replication (experiments/replication.json): its runs so far, and its
    one Welch test once every run of both sides has finished (no look at the estimates
    before: the declaration fixed the seeds, not a stopping rule)."""
    decl, sides, finished, complete = replication_runs(runs, path or reproduce.REPLICATION)
    env, seeds = decl["env"], decl["seeds"]
    power = decl["power"]
    declared = (f"Declared: `{decl['setting']}` ({flags_text(decl['setting'])}) against "
             f"`{decl['baseline']}` on {env}, seeds {seeds_text(seeds)}, "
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
    rows = [[label(s), flags_text(s) or "(the v2 defaults)", seeds_text(k),
             fmt_ci(finals[s]), ", ".join(f"{v:.0f}" for v in finals[s]),
             *(fmt_diff(finals[ours], finals[s]) if s != ours else ("", "")),
             *(fmt_diff(finals[peer], finals[s]) if s != peer else ("", ""))]
            for (_, s), k in cells.items()]
    return table([env, "flags", "seeds", "final eval [95% t-CI]", "per seed",
                  f"minus {label(ours)} [Welch 95% CI]", "p", "minus the peer [Welch 95% CI]",
                  "p"], rows)


def suite_ou_tests(runs, path=None):
    """The pre-declared comparisons of experiments/suite_ou.json on the finished runs:
    (declaration, {(env, setting): finals}, tests), tests None until every run has finished,
    else one (env, setting, diff, low, high, p, Holm p, verdict) per comparison."""
    decl = reproduce.read_json(path or reproduce.SUITE_OU)
    finals, complete = suite_ou_finals(runs, decl)
    if not complete:
        return decl, finals, None
    pairs = [(env, s) for env in decl["envs"] for s in decl["settings"]]
    tests = welch_holm([(finals[env, decl["baseline"]], finals[env, s]) for env, s in pairs],
                       decl["alpha"])
    return decl, finals, [(env, s, *t) for (env, s), t in zip(pairs, tests)]


def suite_ou_block(runs, path=None):
    """The declared comparisons: runs finished per cell until all are in, then the 12-row
    Holm table."""
    decl, finals, tests = suite_ou_tests(runs, path)
    base, n = decl["baseline"], len(decl["seeds"])
    declared = (f"Declared in experiments/suite_ou.json before its first run: at the v2 "
                f"defaults, on seeds {seeds_text(decl['seeds'])}, each setting "
                f"against {label(base)} on the same env, a two-sided Welch test on the final "
                f"eval return, Holm over the {len(decl['envs']) * len(decl['settings'])} "
                f"comparisons, alpha {decl['alpha']}.")
    lines = [declared, ""]
    if tests is None:
        return lines + progress_table(decl["envs"], (base, *decl["settings"]), finals, n,
                                      lambda s: f"{label(s)} (v2)") + [
            "", "The tests are reported once every run has finished."]
    rows = [[env, label(s), flags_text(s), fmt_ci(finals[env, base]), fmt_ci(finals[env, s]),
             fmt_interval(diff, low, high),
             fmt_p(p), fmt_p(p_holm), verdict]
            for env, s, diff, low, high, p, p_holm, verdict in tests]
    return lines + table(["env", "setting", "flags", f"{label(base)} (v2): final eval [95% t-CI]",
                          "setting (v2): final eval [95% t-CI]",
                          f"setting - {label(base)} [Welch 95% CI]", "p (Welch)", "p (Holm)",
                          "verdict"], rows)


def v1_answers(runs, last):
    """{(env, setting): (verdict, its text)} of the study at the v1 defaults, for the settings
    of experiments/suite_ou.json: the paper's strategy from the paper group (its one test per
    env, Welch), the repair from the confirmation (Holm over its family), on finished runs."""
    finished, paper, answers = [r for r in runs if not r.in_progress], PAPER, {}
    for env in reproduce.ENVS:
        base, ou = (pick(finished, {(env, s): paper.get((env, s), [])}) for s in ("trpo",
                                                                                  "trpo_ou"))
        if base and ou and len(base) == len(paper[env, "trpo"]) \
                and len(ou) == len(paper[env, "trpo_ou"]):
            diff, _, _, p = welch([final_eval(r, last) for r in base],
                                  [final_eval(r, last) for r in ou])
            answers[env, "trpo_ou"] = (verdict(diff, p), (f"{diff:+.0f}, p {fmt_p(p)} "
                                                             f"(paper group, {len(ou)} seeds)"))
    conf = reproduce.load_confirmation()
    if conf:
        _, tests, adjusted, complete = confirmation_results(runs, conf, last)
        for (env, a, b, na, _, diff, _, _, _), p_holm in zip(tests, adjusted):
            if complete and b == "trpo":
                answers[env, a] = (verdict(diff, p_holm), (f"{diff:+.0f}, Holm p "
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
        rows.append([label(setting), seeds_text(r.seed for r in rs), fmt_ci(xs),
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


def file_block(path):
    """A committed file that a script writes: its table lines, else all of it as text."""
    text = Path(path).read_text()
    rows = [line for line in text.splitlines() if line.startswith("|")]
    return rows or ["```text", *text.rstrip("\n").splitlines(), "```"]


def docs_blocks(results, last, runs=None):
    """name -> a function giving the block's lines; each reads only committed files.
    ``runs``: load_runs(results), where the caller has it."""
    runs = [r for r in (load_runs(results) if runs is None else runs) if not r.in_progress]
    reruns = [r for r in load_runs(Path(results) / "reruns") if not r.in_progress]
    blocks = {key: (lambda c=cells, rf=refs, k=key: section_lines(runs, k, c, rf, last))
              for key, _, cells, refs in sections()}
    from experiments import colored_noise, workers_check  # they import its formatters
    blocks.update({"suite": lambda: suite_block(runs, last),  # not the section's v1 table
                   "colored_noise": lambda: colored_noise.block(runs),
                   "colored_noise_answer": lambda: colored_noise.answer(runs),
                   "workers_check": lambda: workers_check.block(runs),
                   "suite_short": lambda: suite_short_block(runs, last),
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
    texts[root / results / "PROVENANCE.md"] = provenance_md(root / results)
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
    p.add_argument("--out", default=os.path.join("figures", "results_table.md"),
                   help="the results table's file")
    p.add_argument("--last", type=int, default=3, help="evaluations averaged as final return "
                   "(the results table)")
    p.add_argument("--docs", action="store_true",
                   help="only rewrite the tables of README.md and docs/ (between their "
                   "BEGIN/END markers) and results/PROVENANCE.md, from finished runs")
    p.error = lambda message: sys.exit(f"report.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    if args.last < 1:
        p.error("--last must be at least 1")
    if args.docs and args.last != 3:  # the docs' prose and the declarations say 3
        p.error("--docs writes the committed tables, whose final eval is the mean of the last "
                "3 evaluations: --last does not go with it")
    if not Path(args.results).is_dir():
        p.error(f"--results {args.results} is not a folder")
    if not args.out.strip() or Path(args.out).is_dir():
        p.error(f"--out {args.out!r}: not a file name")
    args.results = str(Path(args.results).resolve())  # from here: --docs works from the root
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C
    try:
        report(args)
    except OSError as e:  # a folder that cannot be written, a full disk: the old files stay
        sys.exit(f"report.py: error: {e.strerror or e}: {e.filename or args.out}")
    except (reproduce.DamagedFile, BadInput) as e:
        sys.exit(f"report.py: error: {e}")
    except KeyboardInterrupt:
        sys.exit("report.py: interrupted; every file it wrote is whole, the others as they were")
    finally:
        signal.signal(signal.SIGTERM, previous)


def report(args):
    runs = load_runs(args.results)
    if args.docs:
        root = Path(__file__).resolve().parent.parent
        if not any(not r.in_progress for r in runs):  # before any write
            raise BadInput(f"no finished run under {args.results}: --docs would empty every "
                           "table of README.md and docs/")
        for path in refresh_docs(root, args.results, args.last, runs=runs):
            print(f"wrote {os.path.relpath(path, root)}")
        return
    if not runs:
        raise BadInput(f"no run with evaluations under {args.results}/<env>/<setting>/"
                       "seed<k>/progress.csv; train some first (python experiments/reproduce.py)")
    text = results_tables(runs, args.last)
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_file(args.out, lambda f: f.write(text + "\n"))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
