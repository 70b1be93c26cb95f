"""Every experiment of the project, as resumable runs of 1M simulator steps each.

A run is one (env, setting, seed); it trains into results/<env>/<setting>/seed<k>/ with
``python trpo_ou.py`` and the setting's flags (``SETTINGS``), or, for the peer
``sb3_trpo``, with ``benchmarks/sb3_trpo.py``. Runs come in groups (``GROUPS``):

* ``paper``: Figures 6-7, TRPO and TRPO + OU; Walker2d-v5 seeds 0-9, Humanoid-v5 seeds 0-4;
* ``ablation``: each part of the strategy alone, both envs, seeds 0-4;
* ``screen``: the sensitivity screen (start_*, explore_*, rho*), Walker2d-v5, seeds 0-2;
* ``confirm``: the settings chosen after screening, on fresh seeds, from
  experiments/confirmation.json (skipped with a note while that file is missing);
* ``peer``: sb3-contrib TRPO, both envs, seeds 0-2;
* ``suite-v1``: TRPO at the v1 defaults on the other 7 MuJoCo tasks (``SUITE``), seeds 0-2;
* ``suite-peer``: sb3-contrib TRPO (rl-zoo settings) on those 7 tasks, seeds 0-2;
* ``replication``: the pre-declared 30-seed replication, experiments/replication.json;
* ``defaults``: the screening of candidate defaults, experiments/defaults.json (its rule
  chooses the v2 defaults).

Every trpo_ou.py run of these groups passes ``--defaults v1``: the study's defaults, pinned.

Resumable: a finished run is skipped, a stopped trpo_ou.py run with a checkpoint is
continued with --resume, anything else starts afresh (--overwrite). Local runs go side by
side (--jobs), seed-major, so a partial grid is balanced. --print-commands prints one
self-contained line per run still to do, for GNU parallel or a Slurm array
(experiments/slurm_array.sh); each line calls this script's --run mode, which does one run
exactly as the local pool does.

    python experiments/reproduce.py                          # groups paper and ablation
    python experiments/reproduce.py --groups screen --seeds 0 --jobs 2
    python experiments/reproduce.py --groups paper --envs Walker2d-v5 --settings trpo_ou
    python experiments/reproduce.py --print-commands --groups screen | parallel -j 16
    python experiments/reproduce.py --run Walker2d-v5 start_T3 1    # one run
"""

import argparse
import csv
import json
import os
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIRMATION = os.path.join(ROOT, "experiments", "confirmation.json")
REPLICATION = os.path.join(ROOT, "experiments", "replication.json")
DEFAULTS = os.path.join(ROOT, "experiments", "defaults.json")
ENVS = ("Walker2d-v5", "Humanoid-v5")
SUITE = (*ENVS, "Hopper-v5", "HalfCheetah-v5", "Ant-v5", "Swimmer-v5", "InvertedPendulum-v5",
         "InvertedDoublePendulum-v5", "Reacher-v5")  # the 9 tasks TRPO benchmarks report
PEER = "sb3_trpo"  # not trpo_ou.py: benchmarks/sb3_trpo.py, sb3-contrib's TRPO

# Setting name -> the trpo_ou.py flags that make it (the defaults are documented there).
SETTINGS = {
    "trpo": [],
    "trpo_ou": ["--ou"],
    "trpo_ou_start": ["--ou-start"],
    "trpo_ou_explore": ["--ou-explore"],
    # Part 1 (start states): warm-up length T, OU sigma, OU start, share of warmed-up resets.
    "start_T1": ["--ou-start", "--warmup-steps", "1"],
    "start_T3": ["--ou-start", "--warmup-steps", "3"],
    "start_T30": ["--ou-start", "--warmup-steps", "30"],
    "start_sigma0": ["--ou-start", "--ou-sigma", "0"],
    "start_sigma0.05": ["--ou-start", "--ou-sigma", "0.05"],
    "start_sigma0.5": ["--ou-start", "--ou-sigma", "0.5"],
    "start_x0stat": ["--ou-start", "--ou-x0", "stationary"],
    "start_p0.25": ["--ou-start", "--warmup-prob", "0.25"],
    "start_p0.5": ["--ou-start", "--warmup-prob", "0.5"],
    # Part 2 (exploration): OU sigma, OU start, time step, white noise of the same std.
    "explore_sigma0.5": ["--ou-explore", "--ou-sigma", "0.5"],
    "explore_sigma1.0": ["--ou-explore", "--ou-sigma", "1.0"],
    "explore_x0stat": ["--ou-explore", "--ou-x0", "stationary"],
    "explore_dt0.1": ["--ou-explore", "--ou-dt", "0.1"],
    "explore_white": ["--ou-explore", "--explore-noise", "white"],
    # Temporally correlated policy noise instead of OU noise on top of the policy.
    "rho0.5": ["--policy-noise-rho", "0.5"],
    "rho0.9": ["--policy-noise-rho", "0.9"],
    "rho0.99": ["--policy-noise-rho", "0.99"],
    PEER: None,
}
SCREEN = [s for s in SETTINGS if s.startswith(("start_", "explore_", "rho"))]


def load_candidates():
    """The candidate defaults of experiments/defaults.json: setting name -> flags."""
    with open(DEFAULTS) as f:
        return json.load(f)["candidates"]


def load_confirmation(path=None):
    """experiments/confirmation.json (or path) as a dict, or None while it does not exist."""
    path = path or CONFIRMATION
    try:
        with open(path) as f:
            conf = json.load(f)
    except FileNotFoundError:
        return None
    for name, flags in conf["settings"].items():
        if name in SETTINGS and SETTINGS[name] != flags:  # one directory, one meaning
            raise ValueError(f"{path}: {name} has flags {flags}, SETTINGS has {SETTINGS[name]}")
    return conf


def flags_of(setting):
    if setting in SETTINGS:
        return SETTINGS[setting]
    conf = load_confirmation()
    if conf and setting in conf["settings"]:
        return conf["settings"][setting]
    if setting in load_candidates():
        return load_candidates()[setting]
    raise KeyError(f"unknown setting {setting!r}: not in SETTINGS, {CONFIRMATION} nor "
                   f"{DEFAULTS}")


# --------------------------------------------------------------------------- groups
# Each group is a function returning its runs as (env, setting, seed) triples.
def paper():
    return [(env, s, k) for env, seeds in (("Walker2d-v5", range(10)), ("Humanoid-v5", range(5)))
            for s in ("trpo", "trpo_ou") for k in seeds]


def ablation():
    return [(env, s, k) for env in ENVS for s in ("trpo_ou_start", "trpo_ou_explore")
            for k in range(5)]


def screen():
    return [("Walker2d-v5", s, k) for s in SCREEN for k in range(3)]


def confirm():
    """The confirmation settings and every setting they are compared with, on its seeds."""
    conf = load_confirmation()
    if conf is None:
        return []
    names = dict.fromkeys([*conf["settings"], *(s for pair in conf.get("comparisons", [])
                                                 for s in pair)])  # no repeats, in order
    return [(env, s, k) for env in conf["envs"] for s in names for k in conf["seeds"][env]]


def seeds_text(seeds):
    """[0, 1, 2, 5] -> '0-2, 5'."""
    spans = []
    for k in sorted(seeds):
        if spans and k == spans[-1][1] + 1:
            spans[-1][1] = k
        else:
            spans.append([k, k])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def peer():
    return [(env, PEER, k) for env in ENVS for k in range(3)]


def suite_v1():
    return [(env, "trpo", k) for env in SUITE[2:] for k in range(3)]


def suite_peer():
    return [(env, PEER, k) for env in SUITE[2:] for k in range(3)]


def replication():
    with open(REPLICATION) as f:
        decl = json.load(f)
    for name, flags in decl["flags"].items():  # the declaration and SETTINGS must agree
        assert SETTINGS[name] == flags, f"{REPLICATION}: {name} has flags {flags}"
    return [(decl["env"], s, k) for s in (decl["baseline"], decl["setting"])
            for k in decl["seeds"]]


def defaults():
    with open(DEFAULTS) as f:
        decl = json.load(f)
    return [(env, s, k) for env in decl["envs"] for s in decl["candidates"]
            for k in decl["seeds"]]


GROUPS = {"paper": paper, "ablation": ablation, "screen": screen, "confirm": confirm,
          "peer": peer, "suite-v1": suite_v1, "suite-peer": suite_peer,
          "replication": replication, "defaults": defaults}


# --------------------------------------------------------------------------- one run
def last_env_steps(run_dir):
    """env_steps of the last complete row of run_dir/progress.csv, 0 if none."""
    try:
        with open(os.path.join(run_dir, "progress.csv"), newline="") as f:
            rows = [r for r in csv.DictReader(f) if (r.get("env_steps") or "").isdigit()]
        return int(rows[-1]["env_steps"]) if rows else 0
    except OSError:
        return 0


def shown(path):
    """A path as the printed commands give it: relative to the repository root if inside."""
    rel = os.path.relpath(path, ROOT)
    return path if rel.startswith("..") else rel


def run_dir_of(results, env, setting, seed):
    return os.path.join(results, env, setting, f"seed{seed}")


def is_finished(run_dir, total_steps):
    """progress.csv reaches the budget. A trpo_ou.py run normally has its final checkpoint.pt
    too; one at its budget without it (a fresh clone: checkpoints are not in git) still
    counts as finished, so that committed results are never overwritten."""
    return last_env_steps(run_dir) >= total_steps


def command_of(env, setting, seed, total_steps, run_dir):
    """The command line of one run (resume a stopped trpo_ou.py run, else start afresh)."""
    if setting == PEER:
        return [sys.executable, os.path.join(ROOT, "benchmarks", "sb3_trpo.py"), "--env", env,
                "--seed", str(seed), "--total-steps", str(total_steps), "--logdir", run_dir,
                "--overwrite", "--quiet"]  # not resumable: a stopped peer run starts afresh
    script = [sys.executable, os.path.join(ROOT, "trpo_ou.py")]
    if os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
        return [*script, "--resume", run_dir, "--quiet"]
    return [*script, "--env", env, "--seed", str(seed), "--total-steps", str(total_steps),
            "--logdir", run_dir, "--overwrite", "--quiet", "--defaults", "v1",
            *flags_of(setting)]


def run(env, setting, seed, total_steps, results):
    """Do one run unless it is finished; stdout and stderr go to the run's stdout.log.

    Returns (exit code, a line saying what happened)."""
    run_dir = run_dir_of(results, env, setting, seed)
    if is_finished(run_dir, total_steps):
        return 0, f"{run_dir}: done, skipped"
    cmd = command_of(env, setting, seed, total_steps, run_dir)
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "stdout.log"), "a") as log:
        code = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    if code == 0 and seed == 0 and setting != PEER:  # one small final policy per cell in git
        shutil.copy(os.path.join(run_dir, "checkpoint.pt"),
                    os.path.join(os.path.dirname(run_dir), "policy_seed0.pt"))
    return code, f"{run_dir}: exit {code}"


# --------------------------------------------------------------------------- CLI
def select(groups, settings=None, envs=None, seeds=None):
    """The runs of the groups that pass the filters, without repeats, seed-major.

    An env in envs that no group names (Pendulum-v1 for a quick check, say) takes the runs
    the group gives Walker2d-v5."""
    runs = []
    for name in groups:
        if name == "confirm" and load_confirmation() is None:
            print(f"group confirm: {shown(CONFIRMATION)} is missing, skipped",
                  file=sys.stderr)
        group = GROUPS[name]()
        named = list(dict.fromkeys(r[0] for r in group))  # in the group's order
        for env in named if envs is None else envs:
            like = env if env in named else "Walker2d-v5"
            runs += [(env, s, k) for e, s, k in group if e == like
                     and (settings is None or s in settings) and (seeds is None or k in seeds)]
    # No repeats; stable sort: every cell gets seed 0 before any gets seed 1.
    return sorted(dict.fromkeys(runs), key=lambda r: r[2])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--groups", nargs="+", default=["paper", "ablation"], choices=list(GROUPS))
    p.add_argument("--settings", "--variants", nargs="+", metavar="SETTING",
                   help="only these settings (default: every setting of the groups)")
    p.add_argument("--envs", nargs="+", help="only these envs (another env takes the "
                   "runs of Walker2d-v5)")
    p.add_argument("--seeds", nargs="+", type=int, help="only these seeds")
    p.add_argument("--total-steps", type=int, default=1_000_000)
    p.add_argument("--results", default=os.path.join(ROOT, "results"),
                   help="folder of <env>/<setting>/seed<k>/ (default: results/)")
    p.add_argument("--jobs", type=int, default=2, help="runs side by side (one per core)")
    p.add_argument("--print-commands", action="store_true",
                   help="print one shell command per run still to do, run nothing")
    p.add_argument("--run", nargs=3, metavar=("ENV", "SETTING", "SEED"),
                   help="do this one run (any env; the setting from SETTINGS or the "
                        "confirmation file)")
    args = p.parse_args(argv)
    results = os.path.abspath(args.results)
    if args.run:
        env, setting, seed = args.run
        try:
            flags_of(setting)
            seed = int(seed)
        except (KeyError, ValueError) as e:
            p.error(str(e))
        code, message = run(env, setting, seed, args.total_steps, results)
        print(message, flush=True)
        sys.exit(code)
    runs = select(args.groups, args.settings, args.envs, args.seeds)
    todo = [r for r in runs if not is_finished(run_dir_of(results, *r), args.total_steps)]
    bare = [r for r in runs if r not in todo and r[1] != PEER and not os.path.exists(
        os.path.join(run_dir_of(results, *r), "checkpoint.pt"))]
    if bare:
        print(f"note: {len(bare)} runs at their budget have no checkpoint.pt (a fresh clone?): "
              "counted as finished; delete a run's directory to redo it", file=sys.stderr)
    if args.print_commands:
        script = shown(os.path.abspath(__file__))
        for env, setting, seed in todo:
            print(shlex.join(["python", script, "--run", env, setting, str(seed),
                              "--total-steps", str(args.total_steps), "--results",
                              shown(results)]))
        return
    print(f"{len(runs)} runs, {len(runs) - len(todo)} finished, {len(todo)} to do", flush=True)
    with ThreadPoolExecutor(args.jobs) as pool:
        for _, message in pool.map(lambda r: run(*r, args.total_steps, results), todo):
            print(message, flush=True)


if __name__ == "__main__":
    main()
