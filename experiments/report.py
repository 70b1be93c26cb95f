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

The blocks themselves are declared.py's (the declared comparisons), suite_blocks.py's and
study_blocks.py's; the table formats tables.py's, the statistics stats.py's, the defaults
rule choose_defaults.py's and PROVENANCE.md provenance.py's. This file is the results table,
the refresh of the docs, and the command line.

Statistics are over seeds (3 to 30): Student-t intervals (plot.t_interval), Welch's t-test
(scipy.stats.ttest_ind), Holm's correction; the suite's aggregate is an interquartile mean
with a stratified bootstrap (scipy.stats.bootstrap), after Agarwal et al. (2021). The figures
are experiments/figures.py's (with plot.py's helpers); plot.py never imports experiments/.

    python experiments/report.py [--results results] [--out figures/results_table.md]
    python experiments/report.py --docs
"""

import argparse
import os
import re
import signal
import sys
from pathlib import Path

import numpy as np

if not __package__:  # run by path (python experiments/report.py): import from the checkout
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
from experiments import colored_noise, reproduce, workers_check
from experiments.declared import (
    confirmation_tests,
    ou_answer_block,
    replication_block,
    suite_ou_block,
)
from experiments.provenance import provenance_md
from experiments.stats import auc
from experiments.study_blocks import (
    draws_block,
    marks_block,
    ou_std_block,
    pooled_block,
    seeds_block,
    warmup_block,
)
from experiments.suite_blocks import (
    aggregate_block,
    defaults_block,
    defaults_table,
    runtime_block,
    suite_block,
    suite_short_block,
    swimmer_gamma_block,
)
from experiments.tables import (
    flags_text,
    fmt_ci,
    fmt_diff,
)
from plot import (
    PAPER_FIGURES,
    WALKS,
    BadInput,
    cells_of,
    final_train,
    label,
    load_runs,
    ordered,
    pick,
    warn,
    write_file,
)


# --------------------------------------------------------------------------- statistics
def mean_eval_return(run):
    """Area under the eval curve over its steps span: the mean return over the run."""
    return auc(run.eval_steps, run.eval_return)


# --------------------------------------------------------------------------- groups of runs
def sections():
    """(key, title, cells, reference cells) of each section of experiments/groups.json, as the
    table and figures use them: cells are (env, setting) -> seeds, in the groups' order.

    References are cells of another group shown beside a section's own (TRPO for the
    p-values, each part alone for the screen), on the envs the section covers."""
    out = []
    for section in reproduce.STUDY["sections"]:
        cells = cells_of([r for name in section["groups"] for r in reproduce.group(name)])
        envs = list(dict.fromkeys(env for env, _ in cells))
        refs = {}
        for ref in section.get("refs", []):
            source = (cells_of(reproduce.group(ref["group"])) if "group" in ref else
                      {(env, s): ref["seeds"] for env in envs for s in ref["settings"]})
            refs.update({c: k for c, k in source.items() if c[1] in ref.get("settings", [c[1]])})
        out.append((section["key"], section["title"], cells, refs))
    return out


# --------------------------------------------------------------------------- tables
def table_rows(runs, cells, refs):
    """One markdown row per (env, setting) with runs; the (env, setting)s without any."""
    envs = ordered({env for env, _ in cells}, PAPER_FIGURES)
    lines, missing = [], []
    for env in envs:
        env_cells = {**{c: k for c, k in refs.items() if c[0] == env},
                     **{c: k for c, k in cells.items() if c[0] == env}}
        group = {c: pick(runs, {c: k}) for c, k in env_cells.items()}
        base = [r.final for r in group.get((env, "trpo"), []) if not r.in_progress]
        for (_, setting), seeds in env_cells.items():
            rs = group[(env, setting)]
            if not rs:
                missing.append(f"{env}/{setting}")
                continue
            final = np.array([r.final for r in rs])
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


def plain_section(runs, key, cells, refs):
    """The markdown of a group's section of the results table (without its heading): a row
    per cell with runs, and its reference rows."""
    lines, missing = table_rows(runs, cells, refs)
    if missing:
        warn(f"{key}: no runs yet for {', '.join(missing)}")
    if not pick(runs, cells):  # only reference rows: nothing of the group to show
        return [f"No runs yet (of {sum(map(len, cells.values()))})."]
    out = HEADER + lines
    if any(c not in cells for c in refs):
        out += ["", "\\* reference rows, from the runs of another group."]
    return out


def confirm_section(runs, key, cells, refs):
    """The confirmation's section: its rows, then its pre-declared tests."""
    conf = reproduce.load_confirmation()
    if conf is None:
        return ["experiments/confirmation.json is missing: no confirmation yet."]
    out = plain_section(runs, key, cells, refs)
    return [*out, "", *confirmation_tests(runs, conf)] if pick(runs, cells) else out


# A section's renderer, by its key; a declared family's shows no estimate before all its
# runs are in.
SECTION_RENDERERS = {"confirm": confirm_section,
                     "replication": lambda runs, *_: replication_block(runs),
                     "suite-ou": lambda runs, *_: suite_ou_block(runs)}


def section_lines(runs, key, cells, refs):
    """The markdown of one group's section of the results table (without its heading)."""
    return SECTION_RENDERERS.get(key, plain_section)(runs, key, cells, refs)


def results_tables(runs, last):
    out = []
    claimed = set()
    for key, title, cells, refs in sections():
        claimed |= {(env, s, k) for (env, s), seeds in cells.items() for k in seeds}
        out += ["", f"## {title}", "", *section_lines(runs, key, cells, refs)]
    other = [r for r in runs if (r.env, r.setting, r.seed) not in claimed]
    if other:
        cells = cells_of(sorted((r.env, r.setting, r.seed) for r in other))
        out += ["", "## Other runs (in no group of experiments/reproduce.py)", "", *HEADER,
                *table_rows(other, cells, {})[0]]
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


def file_block(path):
    """A committed file that a script writes: its table lines, else all of it as text."""
    text = Path(path).read_text()
    rows = [line for line in text.splitlines() if line.startswith("|")]
    return rows or ["```text", *text.rstrip("\n").splitlines(), "```"]


def docs_blocks(results, runs=None):
    """name -> a function giving the block's lines; each reads only committed files.
    ``runs``: load_runs(results), where the caller has it."""
    runs = [r for r in (load_runs(results) if runs is None else runs) if not r.in_progress]
    reruns = [r for r in load_runs(Path(results) / "reruns") if not r.in_progress]
    blocks = {key: (lambda c=cells, rf=refs, k=key: section_lines(runs, k, c, rf))
              for key, _, cells, refs in sections()}
    blocks.update({"suite": lambda: suite_block(runs),  # not the section's v1 table
                   "colored_noise": lambda: colored_noise.block(runs),
                   "colored_noise_answer": lambda: colored_noise.answer(runs),
                   "workers_check": lambda: workers_check.block(runs),
                   "suite_short": lambda: suite_short_block(runs),
                   "aggregate": lambda: aggregate_block(runs),
                   "defaults_rule": lambda: defaults_block(runs),
                   "suite_ou": lambda: suite_ou_block(runs),
                   "ou_answer": lambda: ou_answer_block(runs),
                   "defaults_table": defaults_table,
                   "draws": lambda: draws_block(runs, reruns),
                   "marks": lambda: marks_block(runs, reruns),
                   "warmup": lambda: warmup_block(runs, results),
                   "seeds": lambda: seeds_block(runs),
                   "pooled": lambda: pooled_block(runs),
                   "swimmer_gamma": lambda: swimmer_gamma_block(runs),
                   "runtime": lambda: runtime_block(runs, results),
                   "ou_std": ou_std_block})
    return blocks


def refresh_docs(root=".", results="results", write=True, runs=None):
    """Rewrite every block of README.md and docs/*.md, and results/PROVENANCE.md; return the
    files whose text changed (all of them are left as they were when write is False)."""
    root = Path(root)
    blocks = docs_blocks(root / results, runs)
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
    runs = load_runs(args.results, args.last)  # each run's final: its last --last evaluations
    if args.docs:
        root = Path(__file__).resolve().parent.parent
        if not any(not r.in_progress for r in runs):  # before any write
            raise BadInput(f"no finished run under {args.results}: --docs would empty every "
                           "table of README.md and docs/")
        for path in refresh_docs(root, args.results, runs=runs):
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
