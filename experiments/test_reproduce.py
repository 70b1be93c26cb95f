"""Tests of experiments/reproduce.py's grid (local, printed commands, on Dask), its run
locks and refusals, and of the other scripts of experiments/ that train or score runs
(start_state_check.py), each bad input one line.

Run:  python -m pytest -q experiments/test_reproduce.py
"""
import contextlib
import csv
import dataclasses
import errno
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import plot
import trpo_ou
from experiments import reproduce
from test_trpo_ou import (  # the shared helpers
    TINY_FLAGS,
    read_rows,
    run_main,
    tiny_config,
)

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def checked_runs(tmp_path_factory):
    """results/Pendulum-v1/: three finished tiny runs (two of trpo, one of trpo_ou_start), a
    stray folder (not seed<k>/) and a run whose config.json asks for 1M steps: trained once."""
    results = tmp_path_factory.mktemp("check") / "results" / "Pendulum-v1"
    for setting, seed, kw in [("trpo", 0, {}), ("trpo", 1, {}), ("trpo_ou_start", 0,
                                                                {"ou_start": True})]:
        trpo_ou.train(tiny_config(seed=seed, **kw), str(results / setting / f"seed{seed}"),
                      quiet=True)
    stray = results / "trpo" / "seed0_old"  # not seed<k>/: skipped with a note
    stray.mkdir()
    (stray / "checkpoint.pt").write_bytes(b"")
    unfinished = results / "trpo" / "seed2"  # a checkpoint short of its budget: left out
    trpo_ou.train(tiny_config(seed=2), str(unfinished), quiet=True)
    config = json.loads((unfinished / "config.json").read_text())
    (unfinished / "config.json").write_text(json.dumps({**config, "total_steps": 10**6}))
    return results.parent


class Check:
    """start_state_check.py on a copy of checked_runs in tmp_path, its tiny runs counted as
    the study's (plot.STUDY_STEPS), run 1 of trpo in the confirmation group."""

    def __init__(self, checked_runs, tmp_path, monkeypatch):
        import plot  # the one rule of a finished run, and the study's budget in it
        from experiments import start_state_check
        self.check, self.tmp = start_state_check, tmp_path
        shutil.copytree(checked_runs, tmp_path / "results")
        self.results, self.out = tmp_path / "results" / "Pendulum-v1", tmp_path / "check.md"
        monkeypatch.setattr(self.check, "confirm", lambda: [("Pendulum-v1", "trpo", 1)])
        monkeypatch.setattr(plot, "STUDY_STEPS", tiny_config().total_steps)
        self.scored, real_score = [], self.check.score
        monkeypatch.setattr(self.check, "score",
                            lambda *a: self.scored.append(a) or real_score(*a))

    def rows(self, settings=None, episodes=1, envs=("Pendulum-v1",), out=None):
        """Score (check.csv, check.md) and return the record's rows by (setting, seed, group)."""
        self.check.score_runs(str(self.tmp / "results"), list(envs), settings, episodes,
                              str(out or self.out))
        with open(self.tmp / "check.csv", newline="") as f:
            return {(r["setting"], r["seed"], r["group"]): r for r in csv.DictReader(f)}


@pytest.fixture
def check(checked_runs, tmp_path, monkeypatch):
    return Check(checked_runs, tmp_path, monkeypatch)


def test_start_state_check_scores_no_run_short_of_the_studys_budget(checked_runs, tmp_path,
                                                                    monkeypatch):
    from experiments import start_state_check as check
    shutil.copytree(checked_runs, tmp_path / "results")
    out = tmp_path / "check.md"
    check.score_runs(str(tmp_path / "results"), ["Pendulum-v1"], None, 1, str(out))
    assert not out.exists()  # tiny runs, short of the study's budget: not study policies


def test_start_state_check_scores_each_finished_run_once(check):
    rows = check.rows()
    assert set(rows) == {("trpo", "0", "other"), ("trpo", "1", "confirmation"),
                         ("trpo_ou_start", "0", "other")}
    table = check.out.read_text()
    assert "| Pendulum-v1 | trpo | confirmation | 1 |" in table
    one_seed = next(line for line in table.splitlines() if "| trpo | confirmation |" in line)
    assert "+-" not in one_seed  # one seed has no spread: not "+- 0"
    assert "| Pendulum-v1 | trpo | other | 0 |" in table
    start = rows[("trpo_ou_start", "0", "other")]  # its own warm-up moves its starts
    assert start["plain_return"] != start["warmup_return"]
    alone = check.tmp / "confirmation.md"
    check.check.score_runs(str(check.tmp / "results"), ["Pendulum-v1"], None, 1, str(alone),
                           True)
    assert "| other |" not in alone.read_text() and "| confirmation |" in alone.read_text()
    # a pass over one setting: nothing rescored (every run's row holds), no row lost
    check.rows()
    record, check.scored[:] = ((check.tmp / "check.csv").read_text(), table), []
    check.rows(["trpo_ou_start"])
    assert not check.scored
    assert ((check.tmp / "check.csv").read_text(), check.out.read_text()) == record
    with pytest.raises(trpo_ou.UserError, match="holds runs scored with --episodes 1"):
        check.rows(episodes=2)  # one table, one number of episodes
    assert len(check.rows(envs=["Pendulum-v1"] * 2)) == 3  # an env given twice: once


def test_start_state_check_on_a_fresh_clone_and_on_a_new_version_of_the_scoring(check,
                                                                                monkeypatch):
    rows, results = check.rows(), check.results
    # a fresh clone: no checkpoint.pt; seed 0 is scored from the policy_seed0.pt git keeps,
    # seed 1 keeps its row of the .csv
    os.replace(results / "trpo" / "seed0" / "checkpoint.pt", results / "trpo" / "policy_seed0.pt")
    os.remove(results / "trpo" / "seed1" / "checkpoint.pt")
    again = check.rows()
    assert set(again) == set(rows)
    assert again[("trpo", "0", "other")] == rows[("trpo", "0", "other")]
    assert again[("trpo", "1", "confirmation")] == rows[("trpo", "1", "confirmation")]
    # a new version of the scoring: seed 0 is scored again (git keeps its policy); seed 1,
    # whose checkpoint is gone, keeps its row in the record but leaves the table
    monkeypatch.setattr(check.check, "SCORING", "2")
    check.scored.clear()
    again = check.rows()
    assert sorted(a[0] for a in check.scored) == [str(results / "trpo" / "policy_seed0.pt"), str(
        results / "trpo_ou_start" / "seed0" / "checkpoint.pt")]  # what has a policy still
    assert again[("trpo", "0", "other")]["scoring"] == "2"
    assert again[("trpo", "1", "confirmation")] == rows[("trpo", "1", "confirmation")]
    assert "| trpo | confirmation |" not in check.out.read_text()
    assert "| trpo | other | 0 |" in check.out.read_text()
    monkeypatch.setattr(check.check, "SCORING", "1")
    assert check.rows() == rows  # back at version 1: every row as the first pass made it
    # a record from before the scoring column: its rows are of version 0
    lines = (check.tmp / "check.csv").read_text().splitlines()
    (check.tmp / "check.csv").write_text("\n".join(line.rsplit(",", 1)[0] for line in lines))
    again = check.rows()
    assert again[("trpo", "1", "confirmation")]["scoring"] == "0"  # its checkpoint is gone
    assert again[("trpo", "0", "other")] == rows[("trpo", "0", "other")]  # scored again
    assert "| trpo | confirmation |" not in check.out.read_text()
    seed1 = results / "trpo" / "seed1" / "checkpoint.pt"
    os.replace(results / "trpo" / "policy_seed0.pt", seed1)  # its policy is back: scored again
    assert check.rows()[("trpo", "1", "confirmation")]["scoring"] == "1"
    assert "| trpo | confirmation | 1 |" in check.out.read_text()


def test_start_state_check_drops_the_row_of_a_run_that_changed(check):
    rows, results = check.rows(), check.results
    # another run in seed1/ (its progress.csv ends on another evaluation): its old row goes
    progress = results / "trpo" / "seed1" / "progress.csv"
    lines = progress.read_text().splitlines()
    last = dict(zip(lines[0].split(","), lines[-1].split(",")))
    last["eval_return"] = "-1.5"
    progress.write_text("\n".join([*lines[:-1], ",".join(last.values())]) + "\n")
    os.remove(results / "trpo" / "seed1" / "checkpoint.pt")  # and no policy to score again
    assert set(check.rows()) == {("trpo", "0", "other"), ("trpo_ou_start", "0", "other")}
    for name in ("check.csv", "check.md"):  # afresh: seed 1 gone
        (check.tmp / name).unlink()
    assert check.rows()[("trpo", "0", "other")] == rows[("trpo", "0", "other")]


def test_start_state_check_refuses_damaged_records_and_a_policy_of_another_env(check):
    record = (check.rows(), (check.tmp / "check.csv").read_text())[1]
    (check.tmp / "check.csv").write_text(record.replace(",other,", ",other,x", 1))
    with pytest.raises(trpo_ou.UserError, match=r"check.csv line \d is not a row of this check"):
        check.rows()
    legacy = "\n".join(",".join(r.split(",")[:8]) for r in record.splitlines()) + "\n"
    (check.tmp / "check.csv").write_text(legacy)  # a table from before the record's columns
    with pytest.raises(trpo_ou.UserError, match="lacks episodes, final_eval"):
        check.rows()
    assert (check.tmp / "check.csv").read_text() == legacy  # refused, not overwritten
    (check.tmp / "check.csv").unlink()
    with pytest.raises(trpo_ou.UserError, match="check.md has no record beside it"):
        check.rows()  # a table alone is not overwritten either
    new = check.tmp / "new.md"
    for damaged in (b"", b"\xff\xfe\x00 not a csv"):  # empty (it read a closed file), binary
        (check.tmp / "new.csv").write_bytes(damaged)
        with pytest.raises(trpo_ou.UserError, match="new.csv is not a record of this check"):
            check.rows(out=new)
    (check.tmp / "new.csv").unlink()
    results = check.results
    other = check.tmp / "results" / "InvertedPendulum-v5" / "trpo"  # a Pendulum-v1 policy there
    shutil.copytree(results / "trpo" / "seed0", other / "seed0")
    shutil.copy(results / "trpo" / "seed0" / "checkpoint.pt", other / "policy_seed0.pt")
    os.remove(other / "seed0" / "checkpoint.pt")
    with pytest.raises(trpo_ou.UserError, match="policy_seed0.pt holds a policy for "
                       "Pendulum-v1, not for InvertedPendulum-v5"):
        check.rows(envs=["InvertedPendulum-v5"], out=new)
    (other / "seed0" / "config.json").write_text("{")  # damaged: skipped with a note
    check.check.score_runs(str(check.tmp / "results"), ["InvertedPendulum-v5"], None, 1,
                           str(new))
    assert not new.exists()


# ---- distributed grid (issue 21)
# experiments/reproduce.py on a real Dask cluster on this machine: a scheduler and two
# one-thread workers, one of them SIGKILLed while it trains; plus reproduce.py's small faults.
REPRODUCE = os.path.join(HERE, "experiments", "reproduce.py")




def children_of():
    """{pid: [child pids]} of the processes of this machine (Linux /proc)."""
    children = {}
    for name in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{name}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):  # not a process, or gone meanwhile
            continue
        children.setdefault(ppid, []).append(int(name))
    return children


def descendants(pid, tree):
    found, todo = [], [pid]
    while todo:
        below = tree.get(todo.pop(), [])
        found += below
        todo += below
    return found


def cmdline(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().decode(errors="replace").split("\0")
    except OSError:
        return []


def alive(pid):
    """Running, not a zombie that nobody has reaped yet."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_print_commands_into_a_closed_pipe_is_quiet(tmp_path):
    # The v1 groups: about 400 lines, more than the pipe takes before its reader is gone.
    # The commands (about 40 kB) fit in a default 64 kB pipe: a fast writer could finish
    # before the reader leaves, and exit 0. A 4 kB pipe makes it write after the reader left.
    v1 = [g for g in reproduce.GROUPS if g not in ("suite", "suite-ou", "swimmer-gamma",
                                                   "colored-noise")]
    read_end, write_end = os.pipe()
    import fcntl
    if hasattr(fcntl, "F_SETPIPE_SZ"):  # Linux
        fcntl.fcntl(write_end, fcntl.F_SETPIPE_SZ, 4096)
    p = subprocess.Popen([sys.executable, REPRODUCE, "--print-commands", "--results",
                          str(tmp_path), "--groups", *v1], stdout=write_end,
                         stderr=subprocess.PIPE, text=True)
    os.close(write_end)
    with os.fdopen(read_end) as out:  # closed after one line: what `| head -1` does
        assert out.readline().startswith("python experiments/reproduce.py --run ")
    err = p.stderr.read()
    p.wait()
    assert "Traceback" not in err and p.returncode == 1, err


def test_reproduce_help_gives_defaults_and_examples(capsys):
    with pytest.raises(SystemExit):
        reproduce.main(["--help"])
    out = capsys.readouterr().out
    assert "(default: 1000000)" in out and "(default: 2)" in out and "(default: None)" not in out
    assert out.count("  python experiments/reproduce.py ") == 2
    assert "every worker sees" in out


def test_a_task_on_a_worker_that_cannot_see_the_results_fails_in_one_line(tmp_path):
    # The check runs first on the worker: called here, it needs no cluster. Were it missing,
    # the run would fail at once (no such setting) rather than train.
    with pytest.raises(RuntimeError, match="cannot see the results folder .*shared") as e:
        reproduce.dask_task(HERE, str(tmp_path), ".reproduce-token",
                            ["Pendulum-v1", "no-such-setting", "0", "--results", str(tmp_path)])
    assert "\n" not in str(e.value)
    with pytest.raises(RuntimeError, match="has no repository at"):
        reproduce.dask_task(str(tmp_path), str(tmp_path), ".reproduce-token", [])


@pytest.mark.slow
def test_a_run_directory_has_one_writer(tmp_path, capsys):
    """flock conflicts between two opens of the file, in one process as in two: the lock
    held here stands for a live run of another grid."""
    results, run = tmp_path / "results", tmp_path / "results" / "Pendulum-v1" / "trpo" / "seed0"
    grid = ["--run", "Pendulum-v1", "trpo", "0", "--results", str(results), "--trpo-flags",
            TINY_FLAGS]
    assert reproduce.run("Pendulum-v1", "trpo", 0, 400, str(results), TINY_FLAGS.split())[0] == 0
    before = {p: (run / p).read_bytes() for p in ("checkpoint.pt", "config.json", "progress.csv")}
    capsys.readouterr()
    with reproduce.lock_run_dir(str(run)), pytest.raises(SystemExit) as refused:  # names us
        reproduce.main([*grid, "--total-steps", "800"])
    err = capsys.readouterr().err
    assert refused.value.code == 75 and f"is in use by process {os.getpid()}:" in err
    assert len(err.strip().splitlines()) == 1
    assert {p: (run / p).read_bytes() for p in before} == before  # nothing touched
    with reproduce.lock_run_dir(str(run)):  # free again: the refused grid kept no lock
        pass


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="reads /proc (Linux)")
def test_the_run_holds_the_lock_of_its_directory(tmp_path, monkeypatch):
    # The run's own process holds the lock too: were it only the grid's, a killed grid task
    # would free the directory while its orphan still writes there.
    holds = ("import os, sys, time\n"
             "fds = [os.path.realpath(f'/proc/self/fd/{n}') for n in os.listdir('/proc/self/fd')]\n"
             "if not any(fd.endswith('run.lock') for fd in fds): sys.exit(3)\n"
             "for _ in range(200):  # the grid names this process once it has started\n"
             "    with open(os.path.join(sys.argv[1], 'run.lock')) as f:\n"
             "        if f.read().strip() == str(os.getpid()): sys.exit(0)\n"
             "    time.sleep(0.05)\n"
             "sys.exit(4)\n")
    monkeypatch.setattr(reproduce, "command_of", lambda env, setting, seed, steps, run_dir,
                        flags: [sys.executable, "-c", holds, run_dir])
    code, message = reproduce.run("Pendulum-v1", "trpo", 1, 400, str(tmp_path))
    assert code == 0, message


def test_a_run_that_fails_without_a_word_still_gets_a_reason(tmp_path, monkeypatch):
    # A full disk takes the child's error line with it: its stdout.log stays empty.
    monkeypatch.setattr(reproduce, "command_of", lambda *args: [sys.executable, "-c",
                                                                "raise SystemExit(1)"])
    code, message = reproduce.run("Pendulum-v1", "trpo", 0, 400, str(tmp_path))
    assert code == 1 and message.endswith(": exit 1 (its stdout.log holds no line: a full "
                                          "disk, or a kill?)")


def test_a_run_finished_while_its_lock_was_awaited_is_skipped(tmp_path, monkeypatch):
    answers = iter([False, True])  # not finished when asked first, finished under the lock
    monkeypatch.setattr(reproduce, "is_done", lambda *args: next(answers))
    monkeypatch.setattr(reproduce, "command_of", lambda *args: pytest.fail("started again"))
    assert reproduce.run("Pendulum-v1", "trpo", 0, 400, str(tmp_path))[0] == 0


@pytest.mark.skipif(reproduce.fcntl is None, reason="no flock here (Windows)")
def test_a_run_directory_without_flock_is_one_line(tmp_path, monkeypatch):
    def no_flock(f, how):
        raise OSError(errno.ENOSYS, os.strerror(errno.ENOSYS))
    monkeypatch.setattr(reproduce.fcntl, "flock", no_flock)
    code, message = reproduce.run("Pendulum-v1", "trpo", 0, 400, str(tmp_path))
    assert code == 1 and "cannot take its run.lock: Function not implemented" in message


def test_a_task_waits_while_its_run_is_in_use(tmp_path, monkeypatch):
    # A stand-in reproduce.py that exits 75 (the run directory in use, as reproduce.py --run
    # says while an orphan holds it) but on its third try.
    (tmp_path / "experiments").mkdir()
    (tmp_path / "experiments" / "reproduce.py").write_text(
        "import os, sys\n"
        "tries = len([f for f in os.listdir('.') if f.startswith('try')])\n"
        "open(f'try{tries}', 'w').close()\n"
        "print(f'try {tries}')\n"
        "sys.exit(0 if tries == 2 else 75)\n")
    (tmp_path / ".reproduce-token").touch()
    monkeypatch.setattr(reproduce.time, "sleep", lambda seconds: None)
    assert reproduce.dask_task(str(tmp_path), str(tmp_path), ".reproduce-token", []) == \
        (0, "try 2")
    monkeypatch.setattr(reproduce, "LOCK_WAIT_S", -1)  # waited long enough: its own line
    assert reproduce.dask_task(str(tmp_path), str(tmp_path), ".reproduce-token", []) == \
        (75, "try 3")


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None or
                    not sys.platform.startswith("linux"),
                    reason="needs Dask distributed (pip install -r experiments/requirements.txt)"
                           " and Linux")
@pytest.mark.slow
def test_dask_grid_resumes_the_run_of_a_killed_worker(tmp_path):
    results, total, seeds = tmp_path / "results", 2000, range(2)  # a run for each worker
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    started = []  # every process this test starts, to end by its PID

    def start(name, *cmd, **kw):
        with open(tmp_path / f"{name}.log", "w") as log:  # the child keeps its own copy
            kw.setdefault("stdout", log)
            started.append(subprocess.Popen(cmd, stderr=log, cwd=tmp_path, env=env, **kw))
        return started[-1]

    def worker(name):  # it waits for the scheduler's file, so all three start at once
        return start(name, sys.executable, "-m", "dask", "worker", "--scheduler-file",
                     "scheduler.json", "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                     "--local-directory", str(tmp_path))
    orphans = []
    try:
        start("scheduler", sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1",
              "--port", "0", "--no-dashboard", "--scheduler-file", "scheduler.json")
        workers = [worker("worker0"), worker("worker1")]
        deadline = time.monotonic() + 120  # against a hang, with room for a busy machine
        address = None
        while address is None and time.monotonic() < deadline:
            time.sleep(0.05)
            with contextlib.suppress(OSError, ValueError, KeyError):  # not yet, or not whole
                address = json.loads((tmp_path / "scheduler.json").read_text())["address"]
        grid = start("grid", sys.executable, REPRODUCE, "--groups", "paper", "--envs",
                     "Pendulum-v1", "--settings", "trpo", "--seeds", *map(str, seeds),
                     "--total-steps", str(total), "--results", str(results), "--trpo-flags",
                     TINY_FLAGS, "--scheduler", address, stdout=subprocess.PIPE, text=True)
        run_dirs = [str(results / "Pendulum-v1" / "trpo" / f"seed{k}") for k in seeds]
        killed = None  # the run dir whose worker dies, once it has a checkpoint
        while killed is None and time.monotonic() < deadline and grid.poll() is None:
            time.sleep(0.05)
            ready = [d for d in run_dirs if os.path.exists(os.path.join(d, "checkpoint.pt"))
                     and plot.last_step(d) <= total // 2]  # far from its last row
            tree = children_of() if ready else {}  # a few hundred files: only when needed
            for w in workers:
                below = descendants(w.pid, tree)  # its worker process, the task, trpo_ou.py
                training = [d for d in ready if any(d in cmdline(pid) for pid in below)]
                if training:
                    w.send_signal(signal.SIGKILL)
                    killed, orphans = training[0], below
                    break
        assert killed, "no worker was seen training a run that had a checkpoint"
        straight = {k: run_main("--env", "Pendulum-v1", "--seed", k, "--total-steps", total,
                                "--logdir", tmp_path / f"straight{k}", "--defaults", "v1",
                                *TINY_FLAGS.split()) for k in seeds}
        assert all(r.returncode == 0 for r in straight.values())
        out, _ = grid.communicate(timeout=60)
        assert grid.returncode == 0 and "2 of 2 runs done" in out, out
        assert not [pid for pid in orphans if alive(pid)], "the killed worker's task lives on"
        for k in seeds:
            run_dir = results / "Pendulum-v1" / "trpo" / f"seed{k}"
            assert read_rows(run_dir / "progress.csv") == \
                read_rows(tmp_path / f"straight{k}" / "progress.csv"), k
        with open(os.path.join(killed, "stdout.log")) as f:
            log = f.read()
        # Started once; stopped by the signal its dying parent left it (not run on beside the
        # retry), resumed from its checkpoint, finished once.
        assert [log.count(s) for s in ("training trpo on", "stopped by signal 15", "resuming ",
                                       "finished ")] == [1, 1, 1, 1], log
    finally:
        for p in started:
            p.kill()
            p.wait()
        for pid in orphans:  # should they outlive their worker after all
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("argv, message", [
    (["--groups", "paper", "--envs", "Nope-v5"], "unknown env Nope-v5: "),
    (["--run", "Nope-v5", "trpo", "0"], "unknown env Nope-v5: "),
    (["--run", "Walker2d-v5", "trpo", "abc"], "--run SEED must be an integer in [0, 2^32 - 1]"),
    (["--run", "Walker2d-v5", "nosuch", "0"], "unknown setting 'nosuch': not in SETTINGS"),
    (["--groups", "paper", "--jobs", "0"], "--jobs must be at least 1, got 0"),
    (["--groups", "paper", "--total-steps", "0"], "--total-steps must be at least 1, got 0"),
    (["--groups", "paper", "--settings", "trpo", "nosuch"],
     "--settings nosuch: no such setting in --groups paper; they have trpo, trpo_ou"),
    # a fresh run's line, checked by trpo_ou.py's own parser once, not in every run of a grid
    (["--groups", "paper", "--print-commands", "--trpo-flags", "--nope 1"],
     "--trpo-flags: unrecognized arguments: --nope 1"),
    (["--run", "Pendulum-v1", "trpo", "0", "--trpo-flags", "--batch-steps 0"],
     "--trpo-flags with trpo: --batch-steps must be >= 2"),
    (["--groups", "paper", "--print-commands", "--trpo-flags", "--ou --no-ou-start"],
     "--trpo-flags with trpo: --ou turns both parts on"),
    (["--groups", "paper", "--print-commands", "--trpo-flags", "--logdir x --video y"],
     "--trpo-flags: --logdir, --video are not a training setting"),
    (["--groups", "paper", "--print-commands", "--trpo-flags", "--env Nope-v9"],
     "--trpo-flags: --env is set for each run by the grid"),
    (["--groups", "paper", "--print-commands", "--trpo-flags=--hel"],  # argparse's prefix
     "--trpo-flags: --help is not a training setting"),
    (["--groups", "suite-peer", "--print-commands", "--trpo-flags", "--batch-steps 1024"],
     "--trpo-flags: the runs to start are all the peer's, which takes no trpo_ou.py flags"),
    (["--run", "Swimmer-v5", "sb3_trpo", "0", "--trpo-flags", "--batch-steps 1024"],
     "--trpo-flags: the runs to start are all the peer's, which takes no trpo_ou.py flags"),
    (["--groups", "paper", "--print-commands", "--total-steps", "1000"],
     "trpo_ou.py would refuse the runs of trpo: --batch-steps 2,048 is more than"),
    (["--run", "Pendulum-v1", "trpo", "0", "--print-commands"],  # would run, not print
     "--run does its run: --print-commands does not go with it"),
])
def test_reproduce_refuses_bad_input_in_one_line_before_making_anything(tmp_path, argv,
                                                                       message):
    with pytest.raises(SystemExit) as e:
        reproduce.main([*argv, "--results", str(tmp_path)])
    assert str(e.value).startswith(f"reproduce.py: error: {message}")
    assert "\n" not in str(e.value) and os.listdir(tmp_path) == []


def test_a_results_folder_that_cannot_be_written_is_one_line_before_any_run(tmp_path,
                                                                            monkeypatch):
    # Once for the grid, not once per run: its 60 runs would each fail on their run.lock.
    (tmp_path / "afile").write_text("")
    monkeypatch.setattr(reproduce, "run", lambda *a: pytest.fail("a run was started"))
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--groups", "paper", "--envs", "Pendulum-v1", "--seeds", "0", "1",
                        "--results", str(tmp_path / "afile" / "results")])
    assert str(e.value).startswith("reproduce.py: error: --results: cannot write in ")
    assert "Not a directory" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(SystemExit) as e:  # a file given as the folder itself
        reproduce.main(["--groups", "paper", "--envs", "Pendulum-v1", "--seeds", "0",
                        "--results", str(tmp_path / "afile")])
    assert str(e.value).startswith(f"reproduce.py: error: --results: {tmp_path / 'afile'} is "
                                   "not a folder")
    # A folder that is there but takes no file (a read-only mount, as root sees it too):
    # the check makes a file, so it is refused, and it leaves nothing behind.
    from experiments import start_state_check as check
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))
    monkeypatch.setattr(reproduce.tempfile, "TemporaryFile", read_only)
    monkeypatch.setattr(check, "score_runs", lambda *a: pytest.fail("scored before the check"))
    with pytest.raises(SystemExit) as e:
        check.main(["--out", str(tmp_path / "check.md"), "--results", str(tmp_path)])
    assert str(e.value) == (f"start_state_check.py: error: --out {tmp_path / 'check.md'}: "
                            f"cannot write in {tmp_path}: Read-only file system")
    assert sorted(os.listdir(tmp_path)) == ["afile"]


@pytest.mark.parametrize("name, argv, message", [
    ("provenance", ["--results", "no/such/dir"], "--results no/such/dir is not a"),
    ("choose_defaults", ["--resultz", "x"], "unrecognized arguments: --resultz"),
    ("start_state_check", ["--envs", "Foo-v0"], "unknown env Foo-v0: "),
    ("report", ["--results", "no/such/dir"], "--results no/such/dir is not a folder"),
    ("report", ["--out", ""], "--out '': not a file name"),
])
def test_the_other_scripts_refuse_bad_input_in_one_line(name, argv, message, capsys):
    """Before any measurement or file: a typo costs a second, not a traceback minutes in."""
    module = importlib.import_module(f"experiments.{name}")
    with pytest.raises(SystemExit) as e:
        module.main(argv)
    said = str(e.value.code)
    assert said.startswith(f"{name}.py: error: ") and message in said, said
    assert "\n" not in said


def test_reproduce_checks_only_the_runs_that_would_start_afresh(tmp_path, capsys):
    argv = ["--groups", "paper", "--envs", "Pendulum-v1", "--settings", "trpo", "--seeds", "0",
            "--total-steps", "800", "--results", str(tmp_path), "--print-commands"]
    reproduce.main([*argv, "--trpo-flags", "--batch-steps 400 --quiet --overwrite"])
    assert capsys.readouterr().out.count("--run Pendulum-v1 trpo 0") == 1  # the repeats pass
    with pytest.raises(SystemExit, match="--batch-steps 2,048 is more than --total-steps 800"):
        reproduce.main(argv)  # afresh at the default batch: refused
    trpo_ou.train(tiny_config(total_steps=400), str(tmp_path / "Pendulum-v1/trpo/seed0"),
                  quiet=True)
    reproduce.main(argv)  # a resume takes its own settings: nothing to check
    assert "--run Pendulum-v1 trpo 0" in capsys.readouterr().out


def test_a_failed_run_of_reproduce_says_so_on_stderr(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(reproduce, "run", lambda *a: (1, "its last line"))
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--run", "Pendulum-v1", "trpo", "0", "--results", str(tmp_path)])
    out = capsys.readouterr()
    assert e.value.code == 1 and out.err == "its last line\n" and out.out == ""


@pytest.mark.slow
def test_reproduce_extends_a_run_made_with_a_smaller_budget(tmp_path):
    run_dir = tmp_path / "Pendulum-v1" / "trpo" / "seed1"
    trpo_ou.train(tiny_config(seed=1, total_steps=800), str(run_dir), quiet=True)
    code, said = reproduce.run("Pendulum-v1", "trpo", 1, 1600, str(tmp_path))
    assert code == 0, said  # resumed to the grid's budget, not left at 800 as "finished"
    assert plot.last_step(str(run_dir)) >= 1600
    assert json.loads((run_dir / "config.json").read_text())["total_steps"] == 1600


def test_reproduce_run_with_a_declaration_that_disagrees_is_one_line(tmp_path, monkeypatch):
    def disagrees():
        raise ValueError("experiments/confirmation.json: start_p0.25 has other flags")
    monkeypatch.setattr(reproduce, "load_confirmation", disagrees)
    with pytest.raises(SystemExit, match="^reproduce.py: error: experiments/confirmation.json: "
                                         "start_p0.25 has other flags"):
        reproduce.main(["--run", "Walker2d-v5", "not_in_settings", "0", "--results",
                        str(tmp_path)])
    with pytest.raises(SystemExit, match="--run SEED must be an integer"):
        reproduce.main(["--run", "Walker2d-v5", "trpo", "\u00b2", "--results", str(tmp_path)])


def test_seeds_give_each_selected_cell_its_seeds_new_ones_included():
    runs = reproduce.select(["paper"], seeds=[12])
    assert ("Walker2d-v5", "trpo", 12) in runs and ("Humanoid-v5", "trpo_ou", 12) in runs
    assert {k for _, _, k in runs} == {12} and len(runs) == 4
    assert reproduce.select(["paper"], settings=["trpo"], envs=["Walker2d-v5"], seeds=[0, 1]) \
        == [("Walker2d-v5", "trpo", 0), ("Walker2d-v5", "trpo", 1)]
    out = subprocess.run([sys.executable, os.path.join(HERE, "experiments", "reproduce.py"),
                          "--groups", "paper", "--seeds", "-3", "--print-commands"],
                         capture_output=True, text=True, cwd=HERE, check=False)
    assert out.returncode == 1 and "--seeds must be integers in [0, 2^32 - 1]" in out.stderr
    assert out.stdout == "" and len(out.stderr.strip().splitlines()) == 1


def test_a_v2_setting_runs_its_flags_at_the_v2_defaults_once_they_exist(tmp_path, monkeypatch):
    cmd = reproduce.command_of("Ant-v5", "start_p0.25_v2", 3, 1000, str(tmp_path))
    assert cmd[cmd.index("--defaults") + 1] == "v2"
    assert cmd[-3:] == ["--ou-start", "--warmup-prob", "0.25"]
    cmd = reproduce.command_of("Ant-v5", "start_p0.25", 3, 1000, str(tmp_path))
    assert cmd[cmd.index("--defaults") + 1] == "v1"
    assert {s for _, s, _ in reproduce.suite_ou()} == {"trpo_v2", "trpo_ou_v2", "start_p0.25_v2"}
    assert len(reproduce.suite_ou()) == 90 and len(reproduce.group("suite")) == 45
    cells = reproduce.colored_noise()  # 6 tasks x 3 arms x seeds 3-12
    assert {s for _, s, _ in cells} == {"trpo_v2", "cn0.5_v2", "cn1_v2"} and len(cells) == 180
    cmd = reproduce.command_of("Ant-v5", "cn0.5_v2", 3, 1000, str(tmp_path))
    assert cmd[cmd.index("--defaults") + 1] == "v2" and cmd[-2:] == ["--policy-noise-beta", "0.5"]
    assert reproduce.defaults_missing(["trpo", "start_p0.25", reproduce.PEER]) is None
    monkeypatch.setattr(trpo_ou, "DEFAULTS", {"v1": {}})
    assert "has no defaults v2 yet" in reproduce.defaults_missing(["trpo", "trpo_v2"])
    monkeypatch.setattr(trpo_ou, "DEFAULTS", {"v1": {}, "v2": {}})
    assert reproduce.defaults_missing(["trpo_v2"]) is None


def test_every_committed_run_is_what_reproduce_py_would_run_today():
    """The v1 study keeps reproducing: for each committed trpo_ou.py run, the command that
    reproduce.py gives its cell today makes the Config its config.json records (a default
    changed for v2 without its v1 value in DEFAULTS["v1"] fails here)."""
    parser, checked = trpo_ou.build_parser(), 0
    for path in sorted(Path(HERE, "results").glob("*/*/seed*/config.json")):
        recorded = json.loads(path.read_text())
        env, setting, seed = path.parts[-4], path.parts[-3], int(path.parts[-2][len("seed"):])
        if setting == reproduce.PEER:
            continue
        cmd = reproduce.command_of(env, setting, seed, recorded["total_steps"], "run")
        given = vars(parser.parse_args(cmd[2:]))
        cfg = dataclasses.asdict(trpo_ou.config_of(given))
        differ = {k: (v, cfg[k]) for k, v in recorded.items() if k in cfg and cfg[k] != v}
        assert not differ, f"{path}: {differ}"
        checked += 1
    assert checked >= 160  # the runs of every group so far


def test_reproduce_names_a_damaged_declaration_in_one_line(tmp_path, monkeypatch):
    damaged = tmp_path / "suite_ou.json"
    damaged.write_bytes(b'{"envs": ["Hopper-v5"\xff')
    monkeypatch.setattr(reproduce, "SUITE_OU", str(damaged))
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--groups", "suite-ou", "--print-commands", "--results", str(tmp_path)])
    assert str(e.value).startswith(f"reproduce.py: error: {damaged} is damaged: ")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("script", ["power", "choose_defaults", "colored_noise",
                                    "workers_check"])
def test_a_declaration_script_stops_in_one_line_through_run_script(script, monkeypatch):
    # Each script's entry is reproduce.run_script: a damaged declaration and a stop (Ctrl-C,
    # or SIGTERM made one) each end in one line naming the script.
    source = Path(HERE, "experiments", f"{script}.py").read_text()
    assert f'reproduce.run_script(main, "{script}.py")' in source.split('__name__ == "__main__"')[-1]
    handlers = []  # what it sets, not set in this process
    monkeypatch.setattr(signal, "signal", lambda *a: handlers.append(a))

    def fails(error):
        def main():
            raise error
        return main
    for error, said in [(reproduce.DamagedFile("x.json is damaged: bad"),
                         f"{script}.py: error: x.json is damaged: bad"),
                        (KeyboardInterrupt(), f"{script}.py: interrupted")]:
        with pytest.raises(SystemExit) as e:
            reproduce.run_script(fails(error), f"{script}.py")
        assert str(e.value) == said
    assert handlers == [(signal.SIGTERM, signal.default_int_handler)] * 2  # SIGTERM as Ctrl-C


def test_print_commands_lists_the_runs_of_a_fresh_folder_and_says_when_all_are_done(
        tmp_path, capsys, monkeypatch):
    reproduce.main(["--groups", "paper", "--print-commands", "--results", str(tmp_path / "new")])
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 30 and all(line.startswith("python experiments/reproduce.py --run ")
                                  and line.endswith(f"--results {tmp_path / 'new'}")
                                  for line in out)
    assert not (tmp_path / "new").exists()  # printing makes nothing
    reproduce.main(["--groups", "paper", "--print-commands", "--results", str(tmp_path / "new"),
                    "--total-steps", "2e4"])  # step counts as trpo_ou.py reads them
    assert capsys.readouterr().out.splitlines()[0].endswith(
        f"trpo 0 --total-steps 20000 --results {tmp_path / 'new'}")
    done = ("# all 30 runs of groups paper are done in results; pass a fresh --results folder "
            "to redo them\n")
    reproduce.main(["--groups", "paper", "--print-commands"])  # the committed results/
    assert capsys.readouterr().out == done
    monkeypatch.setattr(reproduce, "run", lambda *a: pytest.fail("a run was started"))
    reproduce.main(["--groups", "paper"])  # the same answer, and nothing run
    assert capsys.readouterr().out == done


@pytest.mark.slow
def test_a_local_grid_says_each_runs_start_log_and_progress(tmp_path, capsys):
    progress = reproduce.Progress([("Pendulum-v1", "trpo", 0)], str(tmp_path), 3000,
                                  every=0.2)
    code, _ = reproduce.run("Pendulum-v1", "trpo", 0, 3000, str(tmp_path),
                                  ["--batch-steps", "100", "--hidden", "16,16", "--vf-epochs",
                                   "2", "--eval-every", "0", "--eval-episodes", "1"], progress)
    out = capsys.readouterr().out.splitlines()
    run_dir = reproduce.shown(reproduce.run_dir_of(str(tmp_path), "Pendulum-v1", "trpo", 0))
    assert code == 0 and out[0] == f"{run_dir}: starts; its log: {run_dir}/stdout.log"
    assert any(line.startswith(f"{run_dir}: ") and " of 3,000 steps, " in line
               and "steps/s; the grid: about " in line for line in out[1:]), out
    # a stopped run resumes, and says so
    rows = (tmp_path / "Pendulum-v1" / "trpo" / "seed0" / "progress.csv").read_text()
    (tmp_path / "Pendulum-v1" / "trpo" / "seed0" / "progress.csv").write_text(
        "\n".join(rows.splitlines()[:11]) + "\n")
    progress = reproduce.Progress([("Pendulum-v1", "trpo", 0)], str(tmp_path), 3000)
    progress.started(reproduce.run_dir_of(str(tmp_path), "Pendulum-v1", "trpo", 0),
                     "x/stdout.log", True)
    assert "resumes at 1,000 of 3,000 steps; its log: x/stdout.log" in capsys.readouterr().out


@pytest.mark.slow
def test_ctrl_c_stops_a_grid_with_status_130(tmp_path):
    proc = subprocess.Popen([sys.executable, REPRODUCE, "--groups", "paper", "--envs",
                             "Pendulum-v1", "--seeds", "0", "--settings", "trpo", "--results",
                             str(tmp_path), "--trpo-flags", "--batch-steps 100 --eval-every 0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    log = tmp_path / "Pendulum-v1" / "trpo" / "seed0" / "progress.csv"
    while not log.exists() and time.monotonic() < deadline:  # the run is training
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "reproduce.py: stopped; the same command goes on" in err and "Traceback" not in err
    assert "starts; its log: " in out


def copy_experiments(root):
    """experiments/ and what reproduce.py imports of the checkout, copied under ``root``."""
    shutil.copytree(Path(HERE) / "experiments", root / "experiments",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for module in ("plot.py", "ou_noise.py"):
        shutil.copy(Path(HERE) / module, root / module)


@pytest.mark.parametrize("damage, says", [
    (lambda g: "{not json", "groups.json is damaged: "),
    (lambda g: json.dumps({k: v for k, v in g.items() if k != "sections"}),
     "groups.json is damaged (KeyError: 'sections')"),
    (lambda g: json.dumps({**g, "groups": {**g["groups"], "paper": {
        "about": "x", "cells": [{"envs": "paper", "settings": ["trpo"]}]}}}),
     "groups.json is damaged (KeyError: 'seeds')"),
    (lambda g: json.dumps({**g, "sections": [{"key": "k", "title": "t", "groups": ["nope"]}]}),
     "groups.json is damaged (KeyError: 'nope')"),
    (None, "groups.json: No such file or directory")])
def test_read_groups_names_a_damaged_groups_json(tmp_path, damage, says):
    groups = tmp_path / "experiments" / "groups.json"
    groups.parent.mkdir()
    if damage is not None:
        groups.write_text(damage(json.loads(Path(reproduce.GROUPS_JSON).read_text())))
    with pytest.raises(plot.BadInput, match=re.escape(says)):
        reproduce.read_groups(str(groups))


@pytest.mark.slow
def test_a_damaged_groups_json_stops_every_script_in_one_line(tmp_path):
    copy_experiments(tmp_path)
    (tmp_path / "experiments" / "groups.json").write_text("{not json")
    for script in ("reproduce.py", "report.py"):  # at import: every script of experiments/
        out = subprocess.run([sys.executable, "-O", str(tmp_path / "experiments" / script),
                              "--help"], capture_output=True, text=True, check=False)
        assert out.returncode == 1 and "groups.json is damaged: " in out.stderr, out.stderr
        assert len(out.stderr.splitlines()) == 1 and "Traceback" not in out.stderr


@pytest.mark.parametrize("name, edit, says", [
    ("suite_ou.json", {"settings": {"trpo_ou": ["--ou-start"]}}, "settings: trpo_ou has flags"),
    ("suite_ou.json", {"total_steps": 10}, "total_steps must be 1000000, got 10"),
    ("colored_noise.json", {"defaults": "v1"}, "defaults must be 'v2', got 'v1'"),
    ("replication.json", {"flags": {"start_p0.25": ["--ou"]}}, "flags: start_p0.25 has flags"),
])
def test_a_declaration_that_disagrees_is_one_line_also_under_python_O(tmp_path, name, edit,
                                                                      says):
    decl = json.loads((Path(HERE) / "experiments" / name).read_text())
    copy_experiments(tmp_path)
    (tmp_path / "experiments" / name).write_text(json.dumps({**decl, **edit}))
    group = {"suite_ou.json": "suite-ou", "colored_noise.json": "colored-noise",
             "replication.json": "replication"}[name]
    out = subprocess.run([sys.executable, "-O", str(tmp_path / "experiments" / "reproduce.py"),
                          "--groups", group, "--print-commands", "--results", str(tmp_path)],
                         capture_output=True, text=True, check=False)
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    assert f"experiments/{name}: {says}" in out.stderr and len(out.stderr.splitlines()) == 1
