"""Every experiment of the project, as resumable runs of 1M simulator steps each.

A run is one (env, setting, seed); it trains into results/<env>/<setting>/seed<k>/ with
``python trpo_ou.py`` and the setting's flags (``SETTINGS``), or, for the peer
``sb3_trpo``, with ``benchmarks/sb3_trpo.py``. Runs come in groups, which
experiments/groups.json holds as data (each with what it is: ``--help`` lists them); a
pre-declared group takes its cells from its declaration (experiments/<name>.json).

Every trpo_ou.py run of these groups passes ``--defaults v1``, the study's defaults, pinned;
a setting named ``<setting>_v2`` is that setting at ``--defaults v2`` (trpo_v2: TRPO at v2).

Resumable: a finished run is skipped, a stopped trpo_ou.py run with a checkpoint is
continued with --resume, anything else starts afresh (--overwrite). Local runs go side by
side (--jobs), seed-major, so a partial grid is balanced. --scheduler ADDRESS sends the runs
to a Dask distributed cluster instead, one task per run (docs/distributed.md; the results
folder must be one that every worker sees). --print-commands prints one self-contained
line per run still to do, for GNU parallel or a Slurm array (experiments/slurm_array.sh).
Every path calls this script's --run mode, which does one run exactly as the local pool does.

The committed results/ holds every run of the study, finished: to run them again (on a
fresh clone, say), pass a fresh --results folder; the figures and the report read it with
``python experiments/figures.py --results NEW`` and ``python experiments/report.py --results
NEW``.

    python experiments/reproduce.py --results new            # groups paper and ablation
    python experiments/reproduce.py --groups paper --print-commands --results new
    python experiments/reproduce.py --groups screen --seeds 0 --jobs 2
    python experiments/reproduce.py --groups paper --envs Walker2d-v5 --settings trpo_ou
    python experiments/reproduce.py --groups screen --scheduler tcp://HOST:8786
    python experiments/reproduce.py --print-commands --groups screen | parallel -j 16
    python experiments/reproduce.py --run Walker2d-v5 start_T3 1    # one run
"""

import signal

if __name__ == "__main__":  # Ctrl-C while this file imports ends it (130), no traceback
    signal.signal(signal.SIGINT, signal.SIG_DFL)

import argparse
import contextlib
import ctypes
import dataclasses
import os
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
import uuid
from concurrent.futures import CancelledError, ThreadPoolExecutor

try:
    import fcntl  # the run-directory lock
except ImportError:  # Windows: one writer per run directory is then the user's care
    fcntl = None

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:  # run by path: import from the checkout
    sys.path.insert(0, ROOT)
import plot  # the one reader of a run, and the one rule of a finished one

CONFIRMATION = os.path.join(ROOT, "experiments", "confirmation.json")
REPLICATION = os.path.join(ROOT, "experiments", "replication.json")
DEFAULTS = os.path.join(ROOT, "experiments", "defaults.json")
DEFAULTS_CHOICE = os.path.join(ROOT, "experiments", "defaults_choice.json")  # the rule's record
SUITE_OU = os.path.join(ROOT, "experiments", "suite_ou.json")
COLORED_NOISE = os.path.join(ROOT, "experiments", "colored_noise.json")
WORKERS_CHECK = os.path.join(ROOT, "experiments", "workers_check.json")
GROUPS_JSON = os.path.join(ROOT, "experiments", "groups.json")


def read_groups(path):
    """groups.json (the groups, their cells and the report's sections, as data), read and
    expanded once: a damaged or incomplete file is a plot.BadInput naming it and what is
    wrong, before anything uses it."""
    try:
        study = plot.read_json(path)
        for kind in ("paper", "suite"):
            check_text(study["envs"][kind])
        check_text(study["settings"]["screen"])
        for name, g in study["groups"].items():
            check_text([g["about"]])
            if "declared" in g:
                check_text([g["declared"]])
            else:
                check_text([s for _, s, _ in plot.group_runs(study, name)])
        for section in study["sections"]:
            check_text([section["key"], section["title"]])
            for name in [*section["groups"], *(r["group"] for r in section.get("refs", [])
                                               if "group" in r)]:
                study["groups"][name]  # a group it names
    except OSError as e:
        raise plot.BadInput(f"{os.path.relpath(path, ROOT)}: {e.strerror or e}") from None
    except (KeyError, TypeError, IndexError, AttributeError, ValueError) as e:
        raise plot.BadInput(f"{os.path.relpath(path, ROOT)} is damaged ({type(e).__name__}: "
                            f"{e}); git checkout it") from None
    return study


def check_text(values):  # a ValueError, which holds under python -O too
    if not all(isinstance(v, str) for v in values):
        raise ValueError(f"not text: {values!r}")


try:  # at import: a script that needs the groups stops in one line
    STUDY = read_groups(GROUPS_JSON)
except plot.BadInput as e:
    raise SystemExit(f"error: {e}") from None
ENVS = tuple(STUDY["envs"]["paper"])  # the paper's two tasks
TOTAL_STEPS = 1_000_000  # every run of the study: agent and warm-up simulator steps
SUITE = tuple(STUDY["envs"]["suite"])  # the 9 tasks TRPO benchmarks report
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
    # Colored (1/f^beta) policy noise, experiments/colored_noise.json.
    "cn0.5": ["--policy-noise-beta", "0.5"],
    "cn1": ["--policy-noise-beta", "1.0"],
    # Two collecting processes, experiments/workers_check.json (issue 40's learning check).
    "w2": ["--workers", "2"],
    # A diagnostic of the suite: the discount of the peer's (rl-zoo's) Swimmer entry.
    "gamma0.9999": ["--gamma", "0.9999"],
    PEER: None,
}
SCREEN = STUDY["settings"]["screen"]  # start_*, explore_*, rho*
V2 = "_v2"  # suffix of a setting at the v2 defaults, such as trpo_v2


DamagedFile = plot.BadInput  # a file of the project that does not parse; one line
read_json = plot.read_json


def run_script(main, name):
    """A declaration script's entry (power.py, choose_defaults.py, colored_noise.py,
    workers_check.py): SIGTERM as Ctrl-C, and a damaged declaration or a stop is one line."""
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        main()
    except DamagedFile as e:
        sys.exit(f"{name}: error: {e}")
    except KeyboardInterrupt:  # what the script writes is written whole or not at all
        sys.exit(f"{name}: interrupted")


def step_count(text):
    """A step count as trpo_ou.py reads one: 1000000, 1_000_000 or 1e6."""
    if text.isdigit():  # as every --run of a grid passes it: no torch to import for it
        return int(text)
    sys.path.insert(0, ROOT)
    import trpo_ou  # only here: it brings torch
    return trpo_ou.count(text)


def read_declaration(path):
    """A pre-declared family's JSON (read_json), whose final score must be the study's: the
    mean of each run's last plot.LAST_EVALS evaluations, which a loaded Run holds as
    ``final``; else a DamagedFile naming the file and the field."""
    decl = read_json(path)
    if decl.get("last_evals", plot.LAST_EVALS) != plot.LAST_EVALS:
        raise DamagedFile(f"{shown(path)}: last_evals must be {plot.LAST_EVALS} (a run's "
                          f"final score, plot.LAST_EVALS), got {decl['last_evals']!r}")
    return decl


def finished_as_declared(runs):
    """The finished runs of ``runs``, scored as every declaration scores them: ``final`` over
    the last plot.LAST_EVALS evaluations, whatever ``last`` they were loaded with (report.py
    and figures.py --last N leave the declared tests as declared)."""
    return [r if r.last_evals == plot.LAST_EVALS else
            dataclasses.replace(r, final=None, last_evals=plot.LAST_EVALS)
            for r in runs if not r.in_progress]


def load_candidates():
    """The candidate defaults of experiments/defaults.json: setting name -> flags."""
    return read_json(DEFAULTS)["candidates"]


def load_confirmation(path=None):
    """experiments/confirmation.json (or path) as a dict, or None while it does not exist."""
    path = path or CONFIRMATION
    try:
        conf = read_json(path)
    except FileNotFoundError:
        return None
    for name, flags in conf["settings"].items():
        if name in SETTINGS and SETTINGS[name] != flags:  # one directory, one meaning
            raise ValueError(f"{path}: {name} has flags {flags}, SETTINGS has {SETTINGS[name]}")
    return conf


def defaults_of(setting):
    """The named set of trpo_ou.py defaults a setting runs at: '<setting>_v2' at v2."""
    return "v2" if setting.endswith(V2) else "v1"


def flags_of(setting):
    if setting.endswith(V2):
        return flags_of(setting[:-len(V2)])
    if setting in SETTINGS:
        return SETTINGS[setting]
    conf = load_confirmation()
    if conf and setting in conf["settings"]:
        return conf["settings"][setting]
    if setting in load_candidates():
        return load_candidates()[setting]
    raise KeyError(f"unknown setting {setting!r}: not in SETTINGS, {shown(CONFIRMATION)} "
                   f"nor {shown(DEFAULTS)}")


# --------------------------------------------------------------------------- groups
# A group's runs are (env, setting, seed) triples, in order: a mean's terms come in that order.
def confirm():
    """The confirmation settings and every setting they are compared with, on its seeds."""
    conf = load_confirmation()
    if conf is None:
        return []
    names = dict.fromkeys([*conf["settings"], *(s for pair in conf.get("comparisons", [])
                                                 for s in pair)])  # no repeats, in order
    return [(env, s, k) for env in conf["envs"] for s in names for k in conf["seeds"][env]]


def check_declared(path, decl, field, v2=False):
    """A declaration's settings (its ``field``) must be SETTINGS' own, and a v2 family's
    defaults and budget the study's: else a DamagedFile naming the file and the field (not an
    assert, which python -O drops)."""
    for name, flags in decl[field].items():
        if SETTINGS.get(name) != flags:
            raise DamagedFile(f"{shown(path)}: {field}: {name} has flags {flags}, SETTINGS "
                              f"{SETTINGS.get(name)}")
    for key, want in ({"defaults": "v2", "total_steps": TOTAL_STEPS} if v2 else {}).items():
        if decl.get(key) != want:
            raise DamagedFile(f"{shown(path)}: {key} must be {want!r}, got {decl.get(key)!r}")


def replication():
    decl = read_declaration(REPLICATION)
    check_declared(REPLICATION, decl, "flags")
    return [(decl["env"], s, k) for s in (decl["baseline"], decl["setting"])
            for k in decl["seeds"]]


def defaults():
    decl = read_json(DEFAULTS)
    return [(env, s, k) for env in decl["envs"] for s in decl["candidates"]
            for k in decl["seeds"]]


def suite_ou():
    """The declared comparisons (experiments/suite_ou.json) and their TRPO baseline at v2."""
    decl = read_declaration(SUITE_OU)
    check_declared(SUITE_OU, decl, "settings", v2=True)
    return [(env, s + V2, k) for env in decl["envs"] for s in (decl["baseline"],
                                                               *decl["settings"])
            for k in decl["seeds"]]


def colored_noise():
    """The declared colored-noise family (experiments/colored_noise.json): each setting and
    the TRPO baseline at v2 on its seeds (TRPO's seeds 3-7 are the suite's runs)."""
    decl = read_declaration(COLORED_NOISE)
    check_declared(COLORED_NOISE, decl, "settings", v2=True)
    return [(env, s + V2, k) for env in decl["envs"] for s in (decl["baseline"],
                                                               *decl["settings"])
            for k in decl["seeds"]]


def workers_check():
    """The declared learning check of --workers 2 (experiments/workers_check.json) and its
    baseline, the committed TRPO at v2 on the same seeds. Each run uses two cores: --jobs 1
    on a 2-core machine."""
    decl = read_declaration(WORKERS_CHECK)
    check_declared(WORKERS_CHECK, decl, "settings", v2=True)
    return [(env, s + V2, k) for env in decl["envs"] for s in (decl["baseline"],
                                                               *decl["settings"])
            for k in decl["seeds"]]


# The groups whose runs a declaration holds, each read by its function above.
DECLARED = {"confirm": confirm, "replication": replication, "defaults": defaults,
            "suite-ou": suite_ou, "colored-noise": colored_noise, "workers-check": workers_check}


def group(name):
    """The runs of the group ``name`` of groups.json, in order."""
    return DECLARED[name]() if name in DECLARED else plot.group_runs(STUDY, name)


GROUPS = list(STUDY["groups"])


# --------------------------------------------------------------------------- one run
def shown(path):
    """A path as the printed commands give it: relative to the repository root if inside."""
    rel = os.path.relpath(path, ROOT)
    return path if rel.startswith("..") else rel


def run_dir_of(results, env, setting, seed):
    return os.path.join(results, env, setting, f"seed{seed}")


def is_done(run_dir, total_steps):
    """plot.finished at the grid's budget. A trpo_ou.py run normally has its final
    checkpoint.pt too; one at its budget without it (a fresh clone: checkpoints are not in
    git) is done all the same, so that committed results are never overwritten."""
    return plot.finished(plot.last_step(run_dir), total_steps)


def command_of(env, setting, seed, total_steps, run_dir, trpo_flags=()):
    """The command line of one run (resume a stopped trpo_ou.py run, else start afresh with
    the setting's flags and then ``trpo_flags``). A resumed run goes to ``total_steps``, so
    that one made with a smaller budget (a quick check) is extended, not left short."""
    if setting == PEER:
        return [sys.executable, os.path.join(ROOT, "benchmarks", "sb3_trpo.py"), "--env", env,
                "--seed", str(seed), "--total-steps", str(total_steps), "--logdir", run_dir,
                "--overwrite", "--quiet"]  # not resumable: a stopped peer run starts afresh
    script = [sys.executable, os.path.join(ROOT, "trpo_ou.py")]
    if os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
        return [*script, "--resume", run_dir, "--total-steps", str(total_steps), "--quiet"]
    return [*script, "--env", env, "--seed", str(seed), "--total-steps", str(total_steps),
            "--logdir", run_dir, "--overwrite", "--quiet", "--defaults", defaults_of(setting),
            *flags_of(setting), *trpo_flags]


def defaults_missing(settings):
    """A one-line error if a setting runs at a named set of defaults that trpo_ou.py does not
    have yet (v2 before the rule of experiments/defaults.json has chosen it), else None."""
    wanted = {defaults_of(s) for s in settings if s != PEER} - {"v1"}
    if not wanted:
        return None
    sys.path.insert(0, ROOT)
    import trpo_ou  # only here: it brings torch
    missing = sorted(wanted - set(trpo_ou.DEFAULTS))
    if not missing:
        return None
    return (f"trpo_ou.py has no defaults {' or '.join(missing)} yet: they are the choice of the "
            f"rule in {shown(DEFAULTS)}, made once its runs have finished")


def starts_afresh(run_dir, total_steps):
    """Whether run() would start this run afresh (not skip it, not resume it)."""
    return not is_done(run_dir, total_steps) and not os.path.exists(
        os.path.join(run_dir, "checkpoint.pt"))


GRID_FLAGS = {"env", "seed", "total_steps", "defaults"}  # each run's, from its cell and the grid


def fresh_run_error(settings, trpo_flags, total_steps):
    """A one-line error if a run of one of ``settings`` started afresh (the setting's flags,
    then ``trpo_flags``, at ``total_steps``) would be refused by trpo_ou.py's own parser and
    checks, else None: a typo, or a budget below a batch, fails here once, not in every run
    of a grid."""
    if trpo_flags and set(settings) == {PEER}:  # else they would go nowhere, without a word
        return "--trpo-flags: the runs to start are all the peer's, which takes no trpo_ou.py flags"
    settings = set(settings) - {PEER}  # the peer takes no trpo_ou.py flags
    if not settings:
        return None
    sys.path.insert(0, ROOT)
    import trpo_ou  # only here: it brings torch

    def refuse(message):
        raise trpo_ou.UserError(message)
    parser = trpo_ou.build_parser()
    parser.error = refuse
    parser.print_help = lambda file=None: refuse("--help is not a training setting")
    fields = {f.name for f in dataclasses.fields(trpo_ou.Config)}
    try:
        given = parser.parse_args(trpo_flags).__dict__.keys()
        for names, why in ((given & GRID_FLAGS, "set for each run by the grid"),
                           (given - fields - {"ou", "quiet", "overwrite"},
                            "not a training setting")):
            if names:
                flags = ", ".join("--" + k.replace("_", "-") for k in sorted(names))
                refuse(f"{flags} {'are' if len(names) > 1 else 'is'} {why}")
    except trpo_ou.UserError as e:
        return f"--trpo-flags: {e}"
    for setting in sorted(settings):
        try:
            given = vars(parser.parse_args(["--total-steps", str(total_steps), "--defaults",
                                            defaults_of(setting), *flags_of(setting),
                                            *trpo_flags]))
            trpo_ou.check_flags(given)
            trpo_ou.config_of(given)
        except trpo_ou.UserError as e:
            return (f"--trpo-flags with {setting}: {e}" if trpo_flags else
                    f"trpo_ou.py would refuse the runs of {setting}: {e}")
    return None


def die_with_parent(sig):
    """A preexec_fn that has the child get ``sig`` when its parent dies (Linux's
    PR_SET_PDEATHSIG), or None elsewhere. A grid worker that is killed then leaves no orphan
    still writing its run beside the retry of its task. The signal comes when the parent
    *thread* ends; ours wait in the call for the child, so that is when the process dies."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up here: the child only calls it
    parent = os.getpid()

    def set_signal():
        prctl(1, int(sig))  # 1: PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before the line above
            os._exit(1)
    return set_signal


def last_line(path):
    try:
        with open(path, errors="replace") as f:
            lines = [line.strip() for line in f if line.strip()]
        return lines[-1] if lines else ""
    except OSError:
        return ""


EX_TEMPFAIL = 75  # --run's exit status when another process holds the run directory


class RunInUse(Exception):
    """Another process holds the run directory; args[0] is the PID its run.lock names."""


def note_owner(lock, pid):
    """Name ``pid`` in run.lock, best effort (a full disk leaves it as it was): the PID only
    names the holder in a refusal."""
    with contextlib.suppress(OSError):
        os.ftruncate(lock.fileno(), 0)
        os.write(lock.fileno(), f"{pid}\n".encode())  # "a+" appends: to the new end, 0


def lock_run_dir(run_dir):
    """An open file that holds an exclusive flock on run_dir/run.lock, which names this
    process; RunInUse while another process holds it. The run's process gets the same open
    file (pass_fds), so the lock lasts while either lives: the orphan of a killed grid task
    keeps its run until it has stopped. The OS drops it with the last of them, kill -9
    included, so a lock is never stale."""
    f = open(os.path.join(run_dir, "run.lock"), "a+")  # noqa: SIM115 (open: the lock's life)
    try:
        if fcntl is not None:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        owner = f.read().strip() or "unknown"
        f.close()
        raise RunInUse(owner) from None
    except OSError:  # a filesystem without flock (Lustre without -o flock), ...
        f.close()
        raise
    note_owner(f, os.getpid())
    return f


def run(env, setting, seed, total_steps, results, trpo_flags=(), progress=None):
    """Do one run unless it is finished, or another process has its directory (exit status
    EX_TEMPFAIL); stdout and stderr go to the run's stdout.log. ``progress``, if given, is a
    Progress that hears of the run's start and, while it trains, of its steps.

    Returns (exit code, a line saying what happened)."""
    run_dir = run_dir_of(results, env, setting, seed)
    if is_done(run_dir, total_steps):
        return 0, f"{run_dir}: done, skipped"
    try:
        os.makedirs(run_dir, exist_ok=True)
        lock = lock_run_dir(run_dir)
    except RunInUse as e:
        return EX_TEMPFAIL, (f"{run_dir} is in use by process {e.args[0]}: a run directory "
                             "has one writer; wait for it to end, or stop it")
    except OSError as e:
        return 1, f"{run_dir}: cannot take its run.lock: {e.strerror or e}"
    with lock:
        if is_done(run_dir, total_steps):  # by the process that held it a moment ago
            return 0, f"{run_dir}: done, skipped"
        if STOPPING:
            return 130, f"{run_dir}: not started, the grid is stopping"
        cmd = command_of(env, setting, seed, total_steps, run_dir, trpo_flags)
        log_path = os.path.join(run_dir, "stdout.log")
        with open(log_path, "a") as log, subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                pass_fds=[lock.fileno()] if fcntl else [],  # Windows has no pass_fds
                env={**os.environ, "TRPO_OU_LOCK_FD": str(lock.fileno())},  # ours: its lock
                preexec_fn=die_with_parent(signal.SIGTERM)) as proc:  # noqa: PLW1509 (prctl only)
            note_owner(lock, proc.pid)  # the process that writes the run
            CHILDREN.add(proc)
            if progress:
                progress.started(run_dir, log_path, "--resume" in cmd)
            while True:  # SIGTERM: trpo_ou.py stops at once; its checkpoint is whole
                try:
                    code = proc.wait(timeout=progress.every if progress else None)
                    break
                except subprocess.TimeoutExpired:
                    progress.training(run_dir)
            CHILDREN.discard(proc)
        if code == 0 and seed == 0 and setting != PEER:  # one small final policy per cell in git
            shutil.copy(os.path.join(run_dir, "checkpoint.pt"),
                        os.path.join(os.path.dirname(run_dir), "policy_seed0.pt"))
    why = last_line(log_path) or "its stdout.log holds no line: a full disk, or a kill?"
    return code, f"{run_dir}: exit {code}" + (f" ({why})" if code else "")


CHILDREN = set()  # the runs in training: a stopped grid stops them (a terminal's Ctrl-C
# reaches them itself; a kill -INT of this process alone does not)
STOPPING = []  # set once the grid stops: a run about to start does not


class Progress:
    """The console's view of a local grid: a line when a run starts (or resumes) naming its
    log, and every ``every`` seconds one per run in training, with its steps of the budget,
    its steps/s, and the time the grid's remaining steps need at the runs' current speed."""

    def __init__(self, todo, results, total_steps, every=60.0):
        self.budget, self.every = total_steps, every
        self.left = {run_dir_of(results, *r): total_steps - min(plot.last_step(
            run_dir_of(results, *r)), total_steps) for r in todo}  # steps still to train
        self.speed, self.seen = {}, {}  # run_dir -> steps/s, (time, steps) last seen

    def started(self, run_dir, log_path, resumed):
        steps = plot.last_step(run_dir)
        self.seen[run_dir] = (time.monotonic(), steps)
        print(f"{shown(run_dir)}: " + (f"resumes at {steps:,} of {self.budget:,} steps"
                                        if resumed else "starts")
              + f"; its log: {shown(log_path)}", flush=True)

    def training(self, run_dir):
        now, steps = time.monotonic(), plot.last_step(run_dir)
        then, before = self.seen.get(run_dir, (now, steps))
        self.seen[run_dir] = (now, steps)
        if now > then and steps > before:
            self.speed[run_dir] = (steps - before) / (now - then)
        self.left[run_dir] = max(self.budget - steps, 0)
        rate = sum(self.speed.values())  # the runs in training side by side
        eta = f"{sum(self.left.values()) / rate / 60:,.0f} min" if rate else "unknown yet"
        print(f"{shown(run_dir)}: {steps:,} of {self.budget:,} steps, "
              f"{self.speed.get(run_dir, 0):,.0f} steps/s; the grid: about {eta} left",
              flush=True)

    def done(self, run_dir):
        self.left[run_dir], _ = 0, self.speed.pop(run_dir, None)


def summary(outcomes):
    """The last line of a grid, from its (exit code, message) pairs; exit status 1 if a run
    failed."""
    failed = sum(code != 0 for code, _ in outcomes)
    print(f"{len(outcomes) - failed} of {len(outcomes)} runs done"
          + (f", {failed} failed (their lines above; each run's log is its stdout.log)"
             if failed else ""), flush=True)
    if failed:
        sys.exit(1)


# --------------------------------------------------------------------------- Dask
LOCK_WAIT_S = 300  # how long a task waits for that process (an orphan stopping) to end


def dask_task(root, results, token, argv):
    """One run on a Dask worker: ``reproduce.py --run`` + ``argv`` in the repository at
    ``root``, once the worker has seen ``results`` (the file ``token`` the submitter put
    there). Dask sends it to the worker by value, with the names of this file it uses."""
    host = socket.gethostname()
    if not os.path.isfile(os.path.join(root, "experiments", "reproduce.py")):
        raise RuntimeError(f"worker {host} has no repository at {root}: every worker needs it "
                           "at the path it has where reproduce.py was started")
    if not os.path.isfile(os.path.join(results, token)):
        raise RuntimeError(f"worker {host} cannot see the results folder {results}: it must be "
                           "one folder that every worker sees (a shared filesystem)")
    cmd = [sys.executable, os.path.join(root, "experiments", "reproduce.py"), "--run", *argv]
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        # SIGKILL: when this worker dies, so does its task; trpo_ou.py below then stops.
        done = subprocess.run(cmd, check=False, cwd=root, capture_output=True, text=True,
                              preexec_fn=die_with_parent(signal.SIGKILL))
        if done.returncode != EX_TEMPFAIL or time.monotonic() > deadline:
            lines = (done.stdout.strip() or done.stderr.strip()).splitlines()
            return done.returncode, lines[-1] if lines else f"{argv[:3]}: exit {done.returncode}"
        time.sleep(2)  # the run is in use, most likely by the orphan of a killed worker


def run_on_dask(address, todo, total_steps, results, trpo_flags):
    """Submit one task per run to the scheduler at ``address``; print a line per finished
    run and return their (exit code, message) pairs."""
    try:
        from distributed import Client, KilledWorker, as_completed
    except ImportError:
        sys.exit("reproduce.py: error: --scheduler needs Dask distributed: "
                 "pip install -r experiments/requirements.txt")
    try:
        client = Client(address, timeout="10s")
    except (OSError, ValueError) as e:  # TimeoutError is an OSError
        sys.exit(f"reproduce.py: error: no Dask scheduler at {address}: {e}")
    token = f".reproduce-{uuid.uuid4().hex}"  # a worker that sees this file sees the folder
    os.makedirs(results, exist_ok=True)
    open(os.path.join(results, token), "w").close()
    outcomes = []
    try:
        print(f"to the Dask scheduler at {address}, {len(client.nthreads())} workers now; "
              f"dashboard (with bokeh on the scheduler's host): {client.dashboard_link}",
              flush=True)
        extra = ["--trpo-flags", shlex.join(trpo_flags)] if trpo_flags else []
        futures = {client.submit(dask_task, ROOT, results, token,
                                 [env, setting, str(seed), "--total-steps", str(total_steps),
                                  "--results", results, *extra],
                                 key=f"reproduce-{env}-{setting}-seed{seed}", retries=0):
                   run_dir_of(results, env, setting, seed) for env, setting, seed in todo}
        for future in as_completed(futures):
            try:
                code, message = future.result()
            except (RuntimeError, OSError, KilledWorker, CancelledError) as e:
                # the task's own error, its worker lost too often, or the scheduler gone
                code, message = 1, f"{futures[future]}: {type(e).__name__}: {e}"
            outcomes.append((code, message))
            print(f"[{len(outcomes)}/{len(futures)}] {message}", flush=True)
    finally:
        os.remove(os.path.join(results, token))
        client.close()
    return outcomes


# --------------------------------------------------------------------------- CLI
def cannot_write(folder, create=False):
    """Why nothing can be written in folder (made first if create), as one line; None if a
    file can be: checked by making one, which leaves nothing behind (permission bits alone
    say nothing of a read-only mount or of root)."""
    if os.path.exists(folder) and not os.path.isdir(folder):
        return f"{shown(folder)} is not a folder"
    try:
        if create:
            os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        return f"cannot write in {shown(folder)}: {e.strerror or e}"
    return None


def unknown_env(envs):
    """A line naming the first of ``envs`` that Gymnasium does not know, else None: checked
    before any run directory is made."""
    import gymnasium as gym
    for env in dict.fromkeys(envs):
        try:
            gym.spec(env)
        except gym.error.Error as e:
            return f"unknown env {env}: {e}"
    return None


def select(groups, settings=None, envs=None, seeds=None):
    """The runs of the groups that pass the filters, without repeats, seed-major.

    An env in envs that no group names (Pendulum-v1 for a quick check, say) takes the runs
    the group gives Walker2d-v5. ``seeds`` replaces each selected cell's seeds: it can add
    seeds that the group does not hold (``--seeds 12 --groups paper``)."""
    runs = []
    for name in groups:
        if name == "confirm" and load_confirmation() is None:
            print(f"group confirm: {shown(CONFIRMATION)} is missing, skipped",
                  file=sys.stderr)
        runs_of_group = group(name)
        named = list(dict.fromkeys(r[0] for r in runs_of_group))  # in the group's order
        for env in named if envs is None else envs:
            like = env if env in named else "Walker2d-v5"
            cells = [(s, k) for e, s, k in runs_of_group if e == like
                     and (settings is None or s in settings)]
            if seeds is not None:
                cells = [(s, k) for s in dict.fromkeys(s for s, _ in cells) for k in seeds]
            runs += [(env, s, k) for s, k in cells]
    # No repeats; stable sort: every cell gets seed 0 before any gets seed 1.
    return sorted(dict.fromkeys(runs), key=lambda r: r[2])


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """--help with each real default (not None or False, not one the help already gives)
    and the examples kept as written."""

    def _get_help_string(self, action):
        if action.default in (None, False) or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


EXAMPLES = """examples:
  python experiments/reproduce.py --groups screen --seeds 0 --jobs 2 --results new
  python experiments/reproduce.py --groups screen --scheduler tcp://HOST:8786 \\
      --results /shared/trpo-ou/results      # a folder every worker sees

results/ holds the study's runs, all finished: pass a fresh --results folder to redo them.
"""


def main(argv=None):
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C: one line, and 130
    try:
        grid(argv)
    except DamagedFile as e:
        sys.exit(f"reproduce.py: error: {e}")
    except KeyboardInterrupt:  # before any run started (checking the runs, importing torch)
        print("reproduce.py: stopped before any run started", file=sys.stderr)
        raise SystemExit(130) from None


def grid(argv):
    groups = "groups:\n" + "".join(textwrap.fill(f"{name}: {g['about']}", 88, initial_indent="  ",
                                                 subsequent_indent="      ") + "\n"
                                   for name, g in STUDY["groups"].items())
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog=f"{groups}\n{EXAMPLES}",
                                formatter_class=HelpFormatter)
    p.add_argument("--groups", nargs="+", default=["paper", "ablation"], choices=GROUPS,
                   metavar="GROUP", help="groups of runs (below, from experiments/groups.json)")
    p.add_argument("--settings", "--variants", nargs="+", metavar="SETTING",
                   help="only these settings (default: every setting of the groups)")
    p.add_argument("--envs", nargs="+", help="only these envs (another env takes the "
                   "runs of Walker2d-v5)")
    p.add_argument("--seeds", nargs="+", type=int, help="the seeds to run for each selected "
                   "cell (default: the group's own), new ones included")
    p.add_argument("--total-steps", type=step_count, default=TOTAL_STEPS,
                   help="budget of each run (1000000, 1_000_000 or 1e6)")
    p.add_argument("--results", default=os.path.join(ROOT, "results"),
                   help="folder of <env>/<setting>/seed<k>/ (default: results/ in the "
                        "repository); with --scheduler, one that every worker sees")
    p.add_argument("--jobs", type=int, default=2, help="runs side by side (one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="send each run to this Dask "
                   "scheduler (tcp://HOST:PORT) as a task, not to --jobs local processes; "
                   "every worker needs the repository at this path and the --results folder "
                   "(a shared filesystem), and one thread per core (docs/distributed.md)")
    p.add_argument("--trpo-flags", metavar="FLAGS", help="more trpo_ou.py flags "
                   "for each run started afresh, as one string (for quick checks, such as "
                   "'--batch-steps 200 --eval-every 0'; not the study's runs)")
    p.add_argument("--print-commands", action="store_true",
                   help="print one shell command per run still to do, run nothing")
    p.add_argument("--run", nargs=3, metavar=("ENV", "SETTING", "SEED"),
                   help="do this one run (any env; the setting from SETTINGS or the "
                        "confirmation file)")
    p.error = lambda message: sys.exit(f"reproduce.py: error: {message} (see --help)")  # one line
    args = p.parse_args(argv)
    results = os.path.abspath(args.results)
    if any(not 0 <= k < 2 ** 32 for k in args.seeds or ()):
        p.error(f"--seeds must be integers in [0, 2^32 - 1], got {args.seeds}")
    try:
        trpo_flags = shlex.split(args.trpo_flags or "")
    except ValueError as e:
        p.error(f"--trpo-flags: {e}")
    if args.scheduler and (args.print_commands or args.run):
        p.error("--scheduler does not go with --print-commands or --run")
    if args.run and args.print_commands:  # it would do the run, not print it
        p.error("--run does its run: --print-commands does not go with it")
    if args.jobs < 1:
        p.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.total_steps < 1:
        p.error(f"--total-steps must be at least 1, got {args.total_steps}")
    if args.run:
        env, setting, seed = args.run
        try:
            flags_of(setting)
        except (KeyError, ValueError) as e:  # unknown, or a declaration that disagrees
            p.error(e.args[0] if e.args else str(e))
        if not (seed.isascii() and seed.isdigit() and int(seed) < 2 ** 32):
            p.error(f"--run SEED must be an integer in [0, 2^32 - 1], got {seed!r}")
        seed = int(seed)
        if unknown_env([env]):
            p.error(unknown_env([env]))
        if defaults_missing([setting]):
            sys.exit(f"reproduce.py: error: {defaults_missing([setting])}")
        if starts_afresh(run_dir_of(results, env, setting, seed), args.total_steps) and (
                error := fresh_run_error([setting], trpo_flags, args.total_steps)):
            p.error(error)
        code, message = run(env, setting, seed, args.total_steps, results, trpo_flags)
        print(message, file=sys.stderr if code else sys.stdout, flush=True)
        sys.exit(code)
    if args.settings:
        known = {s for name in args.groups for _, s, _ in group(name)}
        if set(args.settings) - known:
            p.error(f"--settings {' '.join(sorted(set(args.settings) - known))}: no such "
                    f"setting in --groups {' '.join(args.groups)}; they have "
                    f"{', '.join(sorted(known)) or 'none'}")
    if unknown_env(args.envs or ()):
        p.error(unknown_env(args.envs))
    runs = select(args.groups, args.settings, args.envs, args.seeds)
    todo = [r for r in runs if not is_done(run_dir_of(results, *r), args.total_steps)]
    bare = [r for r in runs if r not in todo and r[1] != PEER and not os.path.exists(
        os.path.join(run_dir_of(results, *r), "checkpoint.pt"))]
    if bare:
        print(f"note: {len(bare)} runs at their budget have no checkpoint.pt (a fresh clone?): "
              "counted as finished; pass a fresh --results folder to redo them", file=sys.stderr)
    if defaults_missing({s for _, s, _ in todo}):
        sys.exit(f"reproduce.py: error: {defaults_missing({s for _, s, _ in todo})}")
    fresh = {s for e, s, k in todo if starts_afresh(run_dir_of(results, e, s, k), args.total_steps)}
    if error := fresh_run_error(fresh, trpo_flags, args.total_steps):
        p.error(error)
    if not todo:  # on stdout, the answer; a shell comment, which `| parallel` or sh skips
        print(f"# all {len(runs)} runs of groups {' '.join(args.groups)} are done in "
              f"{shown(results)}; pass a fresh --results folder to redo them", flush=True)
        return
    if args.print_commands:
        script = shown(os.path.abspath(__file__))
        extra = ["--trpo-flags", args.trpo_flags] if trpo_flags else []
        try:
            for env, setting, seed in todo:
                print(shlex.join(["python", script, "--run", env, setting, str(seed),
                                  "--total-steps", str(args.total_steps), "--results",
                                  shown(results), *extra]))
            sys.stdout.flush()
        except BrokenPipeError:  # `| head`: the reader wants no more lines
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
            sys.exit(1)
        return
    if todo and not args.scheduler and (error := cannot_write(results, create=True)):
        p.error(f"--results: {error}")  # not once per run (workers may see another mount)
    resumable = sum(os.path.exists(os.path.join(run_dir_of(results, *r), "checkpoint.pt"))
                    for r in todo if r[1] != PEER)
    print(f"{len(runs)} runs, {len(runs) - len(todo)} finished, {len(todo)} to do"
          + (f" ({resumable} of them resume from their checkpoint)" if resumable else ""),
          flush=True)
    try:
        if args.scheduler:
            outcomes = run_on_dask(args.scheduler, todo, args.total_steps, results, trpo_flags)
        else:
            outcomes, progress = [], Progress(todo, results, args.total_steps)

            def one(r):
                code, message = run(*r, args.total_steps, results, trpo_flags, progress)
                progress.done(run_dir_of(results, *r))
                return code, message
            with ThreadPoolExecutor(args.jobs) as pool:
                try:
                    for code, message in pool.map(one, todo):
                        outcomes.append((code, message))
                        print(message, flush=True)
                except KeyboardInterrupt:  # no run starts now; those in training stop
                    STOPPING.append(True)
                    pool.shutdown(wait=False, cancel_futures=True)
                    for proc in list(CHILDREN):  # and keep their checkpoint
                        with contextlib.suppress(OSError):
                            proc.send_signal(signal.SIGTERM)
                    raise
    except KeyboardInterrupt:
        print("reproduce.py: stopped; the same command goes on (finished runs are skipped, "
              "stopped ones resume)"
              + ("; runs already started on workers go on there" if args.scheduler else ""),
              file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    summary(outcomes)


if __name__ == "__main__":
    main()
