"""Backfill the code commit of committed runs into their config.json, from git history.

New runs record ``"code": {"commit": <40-hex or null>, "clean": true|false|null}`` when they
start (trpo_ou.py, benchmarks/sb3_trpo.py). For runs committed before that, this script
infers the commit from git's commit times, under one assumption: a run was committed soon
after it finished (the project commits each run as it finishes). Then it started at the
latest at (time of the commit that added its config.json) - (its training time, the last
``time_s`` of progress.csv), and the code it ran is the last commit before that start that
changed a file it executes (trpo_ou.py, ou_noise.py, experiments/reproduce.py; for the peer
benchmarks/sb3_trpo.py). A run during whose window, start to commit, such a file was
committed again could have started on either side of it: its commit stays null. Git cannot
tell whether the working tree had uncommitted changes, so ``clean`` stays null for every
backfilled run. A config.json that already has ``code`` is left alone.

    python experiments/provenance.py            # prints what it would write
    python experiments/provenance.py --write    # writes it; then python plot.py --docs
"""

import argparse
import csv
import json
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OURS = ("trpo_ou.py", "ou_noise.py", "experiments/reproduce.py")
PEER = ("benchmarks/sb3_trpo.py",)


def git(*args):
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          check=True).stdout.split()


def code_commits(files):
    """(commit time, commit) of every commit that changed one of the files, oldest first."""
    out = git("log", "--format=%ct %H", "--", *files)
    return sorted((int(t), h) for t, h in zip(out[::2], out[1::2]))


def inferred_commit(config_path, commits):
    """The code commit of the run whose config.json this is, or None if ambiguous."""
    added = git("log", "--diff-filter=A", "--format=%ct", "--", str(config_path))
    if not added:  # not committed yet: nothing in history to go by
        return None
    committed = int(added[-1])  # the first commit that added it
    with open(config_path.parent / "progress.csv", newline="") as f:
        started = committed - float(list(csv.DictReader(f))[-1]["time_s"])
    before = [h for t, h in commits if t <= started]
    during = [h for t, h in commits if started < t <= committed]
    return before[-1] if before and not during else None


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=str(ROOT / "results"))
    p.add_argument("--write", action="store_true", help="write the code field into config.json")
    args = p.parse_args(argv)
    commits = {files: code_commits(files) for files in (OURS, PEER)}
    for path in sorted(Path(args.results).glob("**/seed*/config.json")):
        config = json.loads(path.read_text())
        if "code" in config:
            continue
        files = PEER if config.get("variant") == "sb3_trpo" else OURS
        commit = inferred_commit(path, commits[files])
        print(f"{os.path.relpath(path.parent, args.results)}: {commit or 'unknown'}")
        if args.write:
            config["code"] = {"commit": commit, "clean": None}
            path.write_text(json.dumps(config, indent=2) + "\n")


if __name__ == "__main__":
    main()
