"""Backfill the code commit of the runs committed before runs recorded it themselves.

New runs record ``"code": {"commit": <40-hex or null>, "clean": true|false|null}`` in their
config.json when they start (trpo_ou.py, benchmarks/sb3_trpo.py). For the older runs the
only known history is what the sessions that ran them wrote down, in the README of the
time: which commit's code ran which cells and seeds. ``STATED`` holds those statements;
this script writes them into config.json. A run they do not cover (results/reruns/) stays
``null``, unknown: commit times cannot tell when a run started. Nobody recorded whether
the tree was clean, so ``clean`` is null for those runs; the first runs of the suite and
the replication (``SUITE_START``) came from a clean checkout made for them.

    python experiments/provenance.py            # prints what it would write
    python experiments/provenance.py --write    # writes it; then python experiments/report.py --docs
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if __name__ == "__main__" and not __package__:  # run by path: import from the checkout
    sys.path[0] = str(ROOT)
import plot  # write_file, seeds_text, finished
from experiments import reproduce  # the groups: which cells and seeds a statement names

CONFIRMED = list(plot.read_json(ROOT / "experiments" / "confirmation.json")["settings"])
SCREEN_LATE = ("start_p0.5", "start_T1")  # the two screening cells run with seeds 7-9
# (env, settings, seeds, commit), in the words of the README that the study sessions kept:
# "Seeds 0-4 were run by commit 74e6c08, seeds 5-6 of Walker2d-v5 by commit 9fc5cfb; seeds
# 7-9, the peer runs and the screening cells start_p0.5 and start_T1 by commit 3d2358c; the
# other screening cells by commit 195837f; the confirmation runs on Walker2d-v5 by commit
# d44b337, those on Humanoid-v5 and the Humanoid-v5 ablation's --ou-start cell by the code
# of commit ae410f7." Seeds 0-4 there are the paper group's and the Walker2d-v5 ablation's.
STATED = [
    *[(env, ("trpo", "trpo_ou"), range(5), "74e6c08") for env in reproduce.ENVS],
    ("Walker2d-v5", ("trpo_ou_start", "trpo_ou_explore"), range(5), "74e6c08"),
    ("Walker2d-v5", ("trpo", "trpo_ou"), range(5, 7), "9fc5cfb"),
    ("Walker2d-v5", ("trpo", "trpo_ou"), range(7, 10), "3d2358c"),
    *[(env, (reproduce.PEER,), range(3), "3d2358c") for env in reproduce.ENVS],
    ("Walker2d-v5", SCREEN_LATE, range(3), "3d2358c"),
    ("Walker2d-v5", tuple(s for s in reproduce.SCREEN if s not in SCREEN_LATE), range(3),
     "195837f"),
    ("Walker2d-v5", (*CONFIRMED, "trpo"), range(10, 15), "d44b337"),
    ("Humanoid-v5", (*CONFIRMED, "trpo_ou_start"), range(5), "ae410f7"),
]
# The first runs of the suite and the replication came from a clean checkout of 5e00a2a,
# made for them; the runs after them record their own commit.
SUITE_START = [
    *[(env, ("trpo", reproduce.PEER), range(3), "5e00a2a") for env in reproduce.SUITE[2:]],
    ("Walker2d-v5", ("trpo", "start_p0.25"), range(30, 60), "5e00a2a"),
]


def full_hash(short):
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", f"{short}^{{commit}}"],
                          capture_output=True, text=True, check=True).stdout.strip()


def stated_code(env, setting, seed):
    """The code field the statements give this run: commit (None: unknown) and clean."""
    for statements, clean in ((STATED, None), (SUITE_START, True)):
        for env_, settings, seeds, short in statements:
            if env == env_ and setting in settings and seed in seeds:
                return {"commit": full_hash(short), "clean": clean}
    return {"commit": None, "clean": None}


def provenance_md(results):
    """results/PROVENANCE.md: the code commit of each cell's finished runs, from their
    config.json (a run still going is left out, as from every docs block);
    experiments/report.py --docs writes it."""
    from experiments.tables import table
    cells = {}
    for path in sorted(Path(results).glob("**/seed*/config.json")):
        if not plot.finished(plot.last_step(path.parent), plot.read_budget(path.parent),
                             study=True):  # as every block counts it
            continue
        try:
            config = reproduce.read_json(path)
            code = config.get("code") or {}
        except (ValueError, AttributeError):  # load_runs has said so
            code = {}
        commit, clean = code.get("commit"), code.get("clean")
        state = ("unknown" if commit is None else
                 f"{commit}" + {True: "", False: ", tree not clean", None: ", clean: unknown"}[clean])
        cell = str(path.parent.parent.relative_to(results))
        cells.setdefault((cell, state), []).append(int(path.parent.name[len("seed"):]))
    rows = [[cell, plot.seeds_text(seeds), state]
            for (cell, state), seeds in sorted(cells.items())]
    return "\n".join([
        "# Provenance of the committed runs", "",
        ("The code commit that ran each run, from the `code` field of its config.json "
         "(`commit`, and `clean`: whether the working tree had no uncommitted change); "
         "\"unknown\" where nobody can tell. Written by `python experiments/report.py --docs`."), "",
        *table(["cell", "seeds", "code commit"], rows)]) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=str(ROOT / "results"))
    p.add_argument("--write", action="store_true", help="write the code field into config.json")
    p.error = lambda message: sys.exit(f"provenance.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    if not os.path.isdir(args.results):
        p.error(f"--results {args.results} is not a folder")
    for path in sorted(Path(args.results).glob("**/seed*/config.json")):
        try:
            config = plot.read_json(path)
        except plot.BadInput as e:  # nothing is written for it
            sys.exit(f"provenance.py: error: {e}")
        if "code" in config:  # recorded by the run itself, or already backfilled
            continue
        rel = Path(os.path.relpath(path.parent, args.results))
        env, setting, seed = rel.parts[-3], rel.parts[-2], int(rel.parts[-1][len("seed"):])
        code = ({"commit": None, "clean": None} if rel.parts[0] == "reruns"
                else stated_code(env, setting, seed))
        print(f"{rel}: {code['commit'] or 'unknown'}")
        if args.write:  # a committed config.json: whole or not at all
            text = json.dumps({**config, "code": code}, indent=2) + "\n"
            try:
                plot.write_file(str(path), lambda f, text=text: f.write(text))
            except OSError as e:  # the file stays as it was
                sys.exit(f"provenance.py: error: {e.strerror or e}: {e.filename}")


if __name__ == "__main__":
    main()
