"""Tests of experiments/ and benchmarks/: the study's statistics and choices, the report
(README/docs blocks), provenance, and experiments/reproduce.py's grid (local and on Dask).

Run:  python -m pytest -q experiments
"""
import contextlib
import csv
import dataclasses
import errno
import importlib.util
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import plot
import trpo_ou
from experiments import choose_confirmation, report, reproduce

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout
TIMING = {"fps", "time_s"}  # wall-clock columns, the only ones allowed to differ between runs
torch.set_num_threads(1)


def tiny_config(**kw):
    base = {"env": "Pendulum-v1", "total_steps": 2000, "batch_steps": 400, "hidden": "16,16",
            "vf_epochs": 2, "eval_every": 1000, "eval_episodes": 1}
    return trpo_ou.Config(**{**base, **kw})


def read_rows(path, drop=TIMING):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def run_main(*args):
    """trpo_ou.main(args) in this process, as a CompletedProcess: the same code path as the
    command line without the seconds of a fresh interpreter. The message of sys.exit(msg),
    which the interpreter would print, goes to stderr."""
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            trpo_ou.main([str(a) for a in args])
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
            if isinstance(e.code, str):
                print(e.code, file=err)
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def run_cli(*args, timeout=120):
    return subprocess.run([sys.executable, os.path.join(HERE, "trpo_ou.py"), *args],
                          capture_output=True, text=True, timeout=timeout, cwd=HERE, check=False)


# --------------------------------------------------------------- the study's statistics, choice
def test_welch_test_against_scipy():
    a, b = [4100, 4500, 3900, 4700, 4300], [60, 1300, 40, 90, 3800, 120]
    diff, low, high, p = report.welch(a, b)
    # The sign is b - a (setting minus TRPO); p and interval are the Welch-Satterthwaite
    # formulas' values, computed once, so an argument swap or a pooled variance fails here.
    assert math.isclose(diff, np.mean(b) - np.mean(a))
    assert math.isclose(p, 0.0021576277174248544, rel_tol=1e-6)
    assert math.isclose(low, -4970.667888748443, rel_tol=1e-6)
    assert math.isclose(high, -1825.9987779182243, rel_tol=1e-6)
    mean, low, high = plot.t_interval(a)
    assert math.isclose(high - mean, 2.7764451051977934 * np.std(a, ddof=1) / math.sqrt(5))


def test_seeds_text_joins_runs_of_seeds():
    assert plot.seeds_text([12, 10, 11, 14]) == "10-12, 14"
    assert plot.seeds_text([3]) == "3" and plot.seeds_text([]) == ""


def fake_run(results, env, setting, seed, final, total=1_000_000):
    """A run of 10 rows to 1M steps whose last three evaluations are `final`."""
    run = results / env / setting / f"seed{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"env": env, "total_steps": total}))
    lines = ["env_steps,train_return,eval_return"]
    lines += [f"{(i + 1) * 100_000},{final / 2},{final if i >= 7 else 0}" for i in range(10)]
    (run / "progress.csv").write_text("\n".join(lines) + "\n")


def test_a_run_short_of_the_studys_budget_is_not_finished(tmp_path, capsys):
    fake_run(tmp_path, "Walker2d-v5", "trpo", 0, 4000)  # 1M steps: finished
    fake_run(tmp_path, "Walker2d-v5", "trpo", 1, 4000)
    (tmp_path / "Walker2d-v5" / "trpo" / "seed1" / "config.json").unlink()  # still 1M steps
    quick = tmp_path / "Walker2d-v5" / "trpo" / "seed2"  # a quick check at its own budget
    quick.mkdir()
    (quick / "config.json").write_text(json.dumps({"env": "Walker2d-v5", "total_steps": 4096}))
    (quick / "progress.csv").write_text("env_steps,train_return,eval_return\n4096,1,9999\n")
    fake_run(tmp_path, "Walker2d-v5", "trpo", 3, 4000)
    (tmp_path / "Walker2d-v5" / "trpo" / "seed3" / "config.json").write_text(
        json.dumps({"total_steps": "1e6"}))  # not a number: as if there were none
    runs = {r.seed: r.in_progress for r in plot.load_runs(tmp_path)}
    assert runs == {0: False, 1: False, 2: True, 3: False}
    err = capsys.readouterr().err
    assert "budget below the study's 1,000,000 steps, so they count as unfinished: " \
        "Walker2d-v5/trpo/seed2" in err and "seed1 has no readable config.json" in err


def test_plot_builds_the_confirmation_table_and_figures(tmp_path):
    results, figures = tmp_path / "results", tmp_path / "figures"
    trpo = [3600, 4200, 3900, 4600, 4200]  # mean 4,100, std 370: p about 0.02
    for k, final in zip(range(10, 15), trpo):  # the confirmation seeds of Walker2d-v5
        fake_run(results, "Walker2d-v5", "trpo", k, final)
        fake_run(results, "Walker2d-v5", "start_p0.25", k, trpo[(k + 2) % 5] + 700)
    fake_run(results, "Walker2d-v5", "rho0.5", 10, 900, total=2_000_000)  # still running
    plot.main(["--results", str(results), "--figures", str(figures)])
    report.main(["--results", str(results), "--out", str(figures / "results_table.md")])
    table = (figures / "results_table.md").read_text()
    confirm = table.split("## Confirmation")[1].split("## ")[0]
    # the same values shifted by 700: the difference is exactly +700
    test = next(line for line in confirm.splitlines() if "start_p0.25 - TRPO" in line)
    assert test.startswith("| Walker2d-v5 | start_p0.25 - TRPO | 5 of 5 vs 5 of 5 | +700 [")
    p, p_holm = (float(x) for x in test.rstrip(" |").split(" | ")[-2:])
    # scipy.stats.ttest_ind(equal_var=False) gives p = 0.0182; Holm over the 10 planned
    # comparisons with one tested: 10 p
    assert p == pytest.approx(0.018, abs=1e-3) and p_holm == pytest.approx(0.182, abs=1e-3)
    assert "**Interim**" in confirm
    assert "rho0.5 - TRPO" not in confirm  # its run is not finished: no test yet
    assert "over the 10 pre-declared comparisons" in confirm and "1 can be tested" in confirm
    assert "| Walker2d-v5 | rho0.5 |" in confirm and "| 900 | 900 | 0/1 |" in confirm
    for name in ("confirmation_Walker2d-v5.png", "confirmation_final_Walker2d-v5.png"):
        assert (figures / name).stat().st_size > 10_000
    # a family whose every comparison has finished runs: no interim mark, no "so far"
    # (confirmation_tests keeps the finished runs itself)
    family = {"envs": ["Walker2d-v5"], "comparisons": [["start_p0.25", "trpo"]]}
    done = report.confirmation_tests(plot.load_runs(results), family, 3)
    assert "over the 1 pre-declared comparisons" in done[-1] and "all are tested" in done[-1]
    assert not any("Interim" in line for line in done)


def test_start_state_check_scores_each_finished_run_once(tmp_path, monkeypatch):
    from experiments import start_state_check as check
    results = tmp_path / "results" / "Pendulum-v1"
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
    monkeypatch.setattr(check, "confirm", lambda: [("Pendulum-v1", "trpo", 1)])
    out = tmp_path / "check.md"
    check.score_runs(str(tmp_path / "results"), ["Pendulum-v1"], None, 1, str(out))
    assert not out.exists()  # tiny runs, short of the study's budget: not study policies
    monkeypatch.setattr(check, "TOTAL_STEPS", tiny_config().total_steps)
    check.score_runs(str(tmp_path / "results"), ["Pendulum-v1"], None, 1, str(out))
    with open(tmp_path / "check.csv", newline="") as f:
        rows = {(r["setting"], r["seed"], r["group"]): r for r in csv.DictReader(f)}
    assert set(rows) == {("trpo", "0", "other"), ("trpo", "1", "confirmation"),
                         ("trpo_ou_start", "0", "other")}
    table = out.read_text()
    assert "| Pendulum-v1 | trpo | confirmation | 1 |" in table
    one_seed = next(line for line in table.splitlines() if "| trpo | confirmation |" in line)
    assert "+-" not in one_seed  # one seed has no spread: not "+- 0"
    assert "| Pendulum-v1 | trpo | other | 0 |" in table
    start = rows[("trpo_ou_start", "0", "other")]  # its own warm-up moves its starts
    assert start["plain_return"] != start["warmup_return"]
    alone = tmp_path / "confirmation.md"
    check.score_runs(str(tmp_path / "results"), ["Pendulum-v1"], None, 1, str(alone), True)
    assert "| other |" not in alone.read_text() and "| confirmation |" in alone.read_text()
    record = (tmp_path / "check.csv").read_text(), table
    scored, real_score = [], check.score
    monkeypatch.setattr(check, "score", lambda *a: scored.append(a) or real_score(*a))

    def check_again(settings=None, episodes=1):
        check.score_runs(str(tmp_path / "results"), ["Pendulum-v1"], settings, episodes,
                         str(out))
        with open(tmp_path / "check.csv", newline="") as f:
            return {(r["setting"], r["seed"], r["group"]): r for r in csv.DictReader(f)}
    # a pass over one setting: nothing rescored (every run's row holds), no row lost
    check_again(["trpo_ou_start"])
    assert not scored and ((tmp_path / "check.csv").read_text(), out.read_text()) == record
    with pytest.raises(trpo_ou.UserError, match="holds runs scored with --episodes 1"):
        check_again(episodes=2)  # one table, one number of episodes
    # a fresh clone: no checkpoint.pt; seed 0 is scored from the policy_seed0.pt git keeps,
    # seed 1 keeps its row of the .csv
    os.replace(results / "trpo" / "seed0" / "checkpoint.pt", results / "trpo" / "policy_seed0.pt")
    os.remove(results / "trpo" / "seed1" / "checkpoint.pt")
    again = check_again()
    assert set(again) == set(rows)
    assert again[("trpo", "0", "other")] == rows[("trpo", "0", "other")]
    assert again[("trpo", "1", "confirmation")] == rows[("trpo", "1", "confirmation")]
    # a new version of the scoring: seed 0 is scored again (git keeps its policy); seed 1,
    # whose checkpoint is gone, keeps its row in the record but leaves the table
    monkeypatch.setattr(check, "SCORING", "2")
    scored.clear()
    again = check_again()
    assert sorted(a[0] for a in scored) == [str(results / "trpo" / "policy_seed0.pt"), str(
        results / "trpo_ou_start" / "seed0" / "checkpoint.pt")]  # what has a policy still
    assert again[("trpo", "0", "other")]["scoring"] == "2"
    assert again[("trpo", "1", "confirmation")] == rows[("trpo", "1", "confirmation")]
    assert "| trpo | confirmation |" not in out.read_text()
    assert "| trpo | other | 0 |" in out.read_text()
    monkeypatch.setattr(check, "SCORING", "1")
    assert check_again() == rows  # back at version 1: every row as the first pass made it
    # a record from before the scoring column: its rows are of version 0
    lines = (tmp_path / "check.csv").read_text().splitlines()
    (tmp_path / "check.csv").write_text("\n".join(line.rsplit(",", 1)[0] for line in lines))
    again = check_again()
    assert again[("trpo", "1", "confirmation")]["scoring"] == "0"  # its checkpoint is gone
    assert again[("trpo", "0", "other")] == rows[("trpo", "0", "other")]  # scored again
    assert "| trpo | confirmation |" not in out.read_text()
    seed1 = results / "trpo" / "seed1" / "checkpoint.pt"
    os.replace(results / "trpo" / "policy_seed0.pt", seed1)  # its policy is back: scored again
    assert check_again()[("trpo", "1", "confirmation")]["scoring"] == "1"
    os.replace(seed1, results / "trpo" / "policy_seed0.pt")
    assert "| trpo | confirmation | 1 |" in out.read_text()
    # another run in seed1/ (its progress.csv ends on another evaluation): its old row goes
    progress = results / "trpo" / "seed1" / "progress.csv"
    lines = progress.read_text().splitlines()
    last = dict(zip(lines[0].split(","), lines[-1].split(",")))
    last["eval_return"] = "-1.5"
    progress.write_text("\n".join([*lines[:-1], ",".join(last.values())]) + "\n")
    assert set(check_again()) == {("trpo", "0", "other"), ("trpo_ou_start", "0", "other")}
    for name in ("check.csv", "check.md"):  # afresh: seed 0 from policy_seed0.pt, seed 1 gone
        (tmp_path / name).unlink()
    assert check_again()[("trpo", "0", "other")] == rows[("trpo", "0", "other")]
    check.score_runs(str(tmp_path / "results"), ["Pendulum-v1"] * 2, None, 1, str(out))
    assert len((tmp_path / "check.csv").read_text().splitlines()) == 1 + 2  # an env given twice
    record = (tmp_path / "check.csv").read_text()
    (tmp_path / "check.csv").write_text(record.replace(",other,", ",other,x", 1))
    with pytest.raises(trpo_ou.UserError, match="check.csv line 2 is not a row of this check"):
        check_again()
    legacy = "\n".join(",".join(r.split(",")[:8]) for r in record.splitlines()) + "\n"
    (tmp_path / "check.csv").write_text(legacy)  # a table from before the record's columns
    with pytest.raises(trpo_ou.UserError, match="lacks episodes, final_eval"):
        check_again()
    assert (tmp_path / "check.csv").read_text() == legacy  # refused, not overwritten
    (tmp_path / "check.csv").unlink()
    with pytest.raises(trpo_ou.UserError, match="check.md has no record beside it"):
        check_again()  # a table alone is not overwritten either
    new = tmp_path / "new.md"
    for damaged in (b"", b"\xff\xfe\x00 not a csv"):  # empty (it read a closed file), binary
        (tmp_path / "new.csv").write_bytes(damaged)
        with pytest.raises(trpo_ou.UserError, match="new.csv is not a record of this check"):
            check.score_runs(str(tmp_path / "results"), ["Pendulum-v1"], None, 1, str(new))
    (tmp_path / "new.csv").unlink()
    other = tmp_path / "results" / "InvertedPendulum-v5" / "trpo"  # a Pendulum-v1 policy there
    shutil.copytree(results / "trpo" / "seed0", other / "seed0")
    shutil.copy(results / "trpo" / "policy_seed0.pt", other / "policy_seed0.pt")
    with pytest.raises(trpo_ou.UserError, match="policy_seed0.pt holds a policy for "
                       "Pendulum-v1, not for InvertedPendulum-v5"):
        check.score_runs(str(tmp_path / "results"), ["InvertedPendulum-v5"], None, 1, str(new))
    (other / "seed0" / "config.json").write_text("{")  # damaged: skipped with a note
    check.score_runs(str(tmp_path / "results"), ["InvertedPendulum-v5"], None, 1, str(new))
    assert not new.exists()


def test_holm_step_down():
    # sorted 0.01, 0.03, 0.04 -> 3 x 0.01, 2 x 0.03, max(1 x 0.04, 0.06); NaN stays out
    adjusted = report.holm([0.04, 0.01, math.nan, 0.03])
    assert np.allclose(adjusted[[0, 1, 3]], [0.06, 0.03, 0.06]) and math.isnan(adjusted[2])
    assert np.allclose(report.holm([0.01, 0.5]), [0.02, 0.5]) and report.holm([0.6, 0.7]).max() == 1
    # a planned family of 4 with 2 tests run: the missing ones count as p = 1
    assert np.allclose(report.holm([0.02, math.nan, 0.01], family=4)[[0, 2]], [0.06, 0.04])


def test_confirmation_choice_follows_the_rule():
    score = {s: (1000.0, 1000.0, 3) for part in choose_confirmation.PARTS.values() for s in part}
    score.update({"start_T1": (4400.0, 3000.0, 3), "start_p0.5": (4400.0, 3500.0, 3),  # a tie
                  "start_p0.25": (4300.0, 9000.0, 3), "explore_white": (4500.0, 0.0, 3),
                  "trpo_ou_explore": (4200.0, 5000.0, 3), "rho0.99": (900.0, 0.0, 3),
                  "rho0.9": (2000.0, 0.0, 3)})
    conf = choose_confirmation.choose(score)
    both = "both_start_p0.5_explore_white"
    assert list(conf["settings"]) == ["start_p0.5", "start_T1", "explore_white", "rho0.9", both]
    assert conf["settings"][both] == ["--ou", "--warmup-prob", "0.5", "--explore-noise", "white"]
    assert conf["comparisons"] == [[s, "trpo"] for s in conf["settings"]]
    assert conf["seeds"] == {"Walker2d-v5": [10, 11, 12, 13, 14], "Humanoid-v5": [0, 1, 2, 3, 4]}


def test_combined_setting_gives_each_part_its_own_ou_settings():
    cc = choose_confirmation
    assert cc.combined("trpo_ou_start", "trpo_ou_explore") == ("trpo_ou", ["--ou"])
    def part(cfg, k):  # what the part k of the strategy runs with
        return ({**trpo_ou.warmup_settings(cfg, None), "on": cfg.ou_start} if k == 1 else
                {**trpo_ou.ou_settings(cfg, 2), "on": cfg.ou_explore, "noise": cfg.explore_noise})
    for part1 in cc.PARTS["part 1"]:
        for part2 in cc.PARTS["part 2"]:
            name, flags = cc.combined(part1, part2)
            given = vars(trpo_ou.build_parser().parse_args(["--env", "Walker2d-v5", *flags]))
            both = trpo_ou.config_of(given)
            assert part(both, 1) == part(cc.config(part1), 1), (part1, part2)
            assert part(both, 2) == part(cc.config(part2), 2), (part1, part2)
    name, flags = cc.combined("start_sigma0.05", "explore_sigma0.5")
    assert name == "both_start_sigma0.05_explore_sigma0.5"
    cfg = trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(["--env", "Pendulum-v1", *flags])))
    sampler = trpo_ou.Sampler(cfg, np.random.SeedSequence(0))
    assert (sampler.warmup.noise.sigma, sampler.explore.sigma) == (0.05, 0.5)


# ---- docs, provenance, statistics (issue 20)
def test_committed_docs_tables_are_what_report_docs_writes():
    # Every block of README.md and docs/*.md, and results/PROVENANCE.md, as `python
    # experiments/report.py --docs` writes them from the committed results/: a table edited
    # by hand, or one left stale after new runs, fails here.
    changed = report.refresh_docs(HERE, write=False)
    assert not changed, ("stale, run python experiments/report.py --docs: "
                         f"{[str(p) for p in changed]}")


def test_every_link_of_the_readme_and_docs_resolves():
    # A guide whose links lead nowhere misleads: every relative link of README.md and
    # docs/*.md names a committed file, and every #anchor a heading of its page (GitHub's
    # slugs: lower case, punctuation dropped, spaces to hyphens).
    import re

    def slugs(page):  # a repeated heading gets -1, -2, ...; a "# " line of code is none
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.DOTALL)
        seen = {}
        for head in re.findall(r"^#+ (.+)$", text, re.MULTILINE):
            slug = re.sub(r"[^\w\- ]", "", head.strip().lower()).replace(" ", "-")
            seen[slug] = seen.get(slug, -1) + 1
            yield slug + (f"-{seen[slug]}" if seen[slug] else "")
    broken, root = [], Path(HERE)
    for page in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.DOTALL)  # no code
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target):  # https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            if not dest.exists() or (anchor and anchor not in set(slugs(dest))):
                broken.append(f"{page.name}: {target}")
    assert not broken, broken


def test_report_docs_rewrites_only_the_blocks(tmp_path):
    (tmp_path / "docs").mkdir()
    doc = tmp_path / "docs" / "page.md"
    doc.write_text("Prose 1234 stays.\n<!-- BEGIN ou_std -->\n| edited |\n<!-- END ou_std -->\nEnd.\n")
    results = tmp_path / "results"
    results.mkdir()
    assert report.refresh_docs(tmp_path) == [doc, results / "PROVENANCE.md"]
    text = doc.read_text()
    assert text.startswith("Prose 1234 stays.\n<!-- BEGIN ou_std -->\n| steps after x0 = 0")
    assert "| stationary | 0.365 |" in text and text.endswith("<!-- END ou_std -->\nEnd.\n")
    assert report.refresh_docs(tmp_path) == []  # deterministic: a second pass changes nothing


def test_report_docs_on_a_full_disk_says_which_files_it_rewrote_before(tmp_path, monkeypatch):
    (tmp_path / "docs").mkdir()
    (tmp_path / "results").mkdir()
    for name in ("a.md", "b.md"):
        (tmp_path / "docs" / name).write_text("<!-- BEGIN ou_std -->\n<!-- END ou_std -->\n")
    real = report.write_file

    def full_at_b(path, write, mode="w"):
        if path.name == "b.md":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, write, mode)
    monkeypatch.setattr(report, "write_file", full_at_b)
    with pytest.raises(OSError) as e:
        report.refresh_docs(tmp_path)
    assert e.value.strerror == (f"{os.strerror(errno.ENOSPC)} (rewritten before it: docs/a.md; "
                                "the same command writes the rest)")
    assert "steps after x0" in (tmp_path / "docs" / "a.md").read_text()


# ---- distributed grid (issue 21)
# experiments/reproduce.py on a real Dask cluster on this machine: a scheduler and two
# one-thread workers, one of them SIGKILLed while it trains; plus reproduce.py's small faults.
REPRODUCE = os.path.join(HERE, "experiments", "reproduce.py")
TINY_FLAGS = "--batch-steps 100 --hidden 16,16 --vf-epochs 2 --eval-every 0 --eval-episodes 1"
# 20 iterations of 2,000 steps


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


def test_print_commands_into_a_closed_pipe_is_quiet(tmp_path):
    # The v1 groups: about 400 lines, more than the pipe takes before its reader is gone.
    # The commands (about 40 kB) fit in a default 64 kB pipe: a fast writer could finish
    # before the reader leaves, and exit 0. A 4 kB pipe makes it write after the reader left.
    v1 = [g for g in reproduce.GROUPS if g not in ("suite", "suite-ou", "swimmer-gamma")]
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
    assert reproduce.run("Pendulum-v1", "trpo", 0, 800, str(results),
                         TINY_FLAGS.split())[0] == 0  # free again
    assert reproduce.last_env_steps(str(run)) == 800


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
    monkeypatch.setattr(reproduce, "is_finished", lambda *args: next(answers))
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
                     and reproduce.last_env_steps(d) <= total // 2]  # far from its last row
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


@pytest.mark.parametrize("script, argv, message", [
    ("benchmarks/throughput.py", ["--steps", "0"], "--steps must be at least 1, got 0"),
    ("benchmarks/throughput.py", ["--repeats", "0"], "--repeats must be at least 1, got 0"),
    ("benchmarks/throughput.py", ["--envs", "Walker2d-v5", "Nope-v5"], "unknown env 'Nope-v5'"),
    ("benchmarks/profile_iteration.py", ["--iterations", "0"], "--iterations must be at least"),
    ("benchmarks/sb3_trpo.py", ["--seed", "-1"], "--seed must be an integer in [0, 2^32 - 1]"),
    ("benchmarks/sb3_trpo.py", ["--total-steps", "x"], "argument --total-steps: invalid int"),
    ("experiments/provenance.py", ["--results", "no/such/dir"], "--results no/such/dir is not a"),
    ("experiments/choose_defaults.py", ["--resultz", "x"], "unrecognized arguments: --resultz"),
    ("experiments/start_state_check.py", ["--envs", "Foo-v0"], "unknown env Foo-v0: "),
])
def test_the_other_scripts_refuse_bad_input_in_one_line(script, argv, message, capsys):
    """Before any measurement or file: a typo costs a second, not a traceback minutes in."""
    folder, name = os.path.split(script)
    sys.path.insert(0, os.path.join(HERE, folder))
    try:
        module = __import__(name[:-3])
    finally:
        sys.path.pop(0)
    try:
        code = module.main(argv)
        said = capsys.readouterr().err.strip()  # sb3_trpo.py returns its status
    except SystemExit as e:
        code, said = e.code, str(e.code)
    assert code and said.startswith(f"{name}: error: ") and message in said, said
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


def test_reproduce_extends_a_run_made_with_a_smaller_budget(tmp_path):
    run_dir = tmp_path / "Pendulum-v1" / "trpo" / "seed1"
    trpo_ou.train(tiny_config(seed=1, total_steps=800), str(run_dir), quiet=True)
    code, said = reproduce.run("Pendulum-v1", "trpo", 1, 1600, str(tmp_path))
    assert code == 0, said  # resumed to the grid's budget, not left at 800 as "finished"
    assert reproduce.last_env_steps(str(run_dir)) >= 1600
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


def test_the_replications_stated_power_is_not_rewritten(tmp_path):
    from experiments import power
    before = Path(power.DECLARATION).read_text()
    assert "power" in json.loads(before)  # stated before the replication's first run
    with pytest.raises(SystemExit, match="^power.py: error: experiments/replication.json "
                                         "states its power already; it stands$"):
        power.main(["--write"])
    with pytest.raises(SystemExit, match="^power.py: error: --results .* is not a folder$"):
        power.main(["--results", str(tmp_path / "none")])
    with pytest.raises(SystemExit, match="0 finished trpo runs on Walker2d-v5, 0 finished "
                       "start_p0.25 runs .* it needs 2 a side$"):  # not scipy's NaN message
        power.main(["--results", str(tmp_path)])
    assert Path(power.DECLARATION).read_text() == before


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


def test_the_replication_reports_its_test_only_when_every_run_has_finished(tmp_path):
    decl = {**json.loads(Path(reproduce.REPLICATION).read_text()), "seeds": [0, 1, 2]}
    (tmp_path / "decl.json").write_text(json.dumps(decl))

    def run(setting, seed, final):
        steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
        return plot.Run("Walker2d-v5", setting, seed, 1e6, False, steps,
                        np.full(3, float(final)), steps, np.full(3, 1.0))
    base, other = [run("trpo", k, v) for k, v in enumerate((4000, 4200, 3800))], \
        [run("start_p0.25", k, v) for k, v in enumerate((4500, 4700, 4300))]
    partial = "\n".join(report.replication_block(base + other[:2], tmp_path / "decl.json"))
    assert "| start_p0.25 | 2 of 3 |" in partial and "Welch 95% CI]" not in partial
    going = other[:2] + [dataclasses.replace(other[2], in_progress=True)]  # not finished yet
    partial = "\n".join(report.replication_block(base + going, tmp_path / "decl.json"))
    assert "| start_p0.25 | 2 of 3 |" in partial and "Welch 95% CI]" not in partial
    whole = "\n".join(report.replication_block(base + other, tmp_path / "decl.json"))
    diff, low, high, p = report.welch([4000, 4200, 3800], [4500, 4700, 4300])
    assert f"| +500 [{low:+.0f}, {high:+.0f}] | {p:.3f} |" in whole and diff == 500
    assert "| trpo | 3 | 4000 [" in whole and "| 4000 | 200 | 3/3 |  |  |" in whole  # std ddof 1
    figure = tmp_path / "f.png"
    plot.plot_replication(base + going, figure, tmp_path / "decl.json")  # not before all are in
    assert not figure.exists()
    plot.plot_replication(base + other, figure, tmp_path / "decl.json")
    assert figure.stat().st_size > 10_000


def test_the_swimmer_gamma_diagnostic_compares_each_side_with_ours_at_gamma_099():
    def run(setting, seed, final):
        steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
        return plot.Run("Swimmer-v5", setting, seed, 1e6, False, steps,
                        np.full(3, float(final)), steps, np.full(3, 1.0))
    low_g, high_g = [100 + k for k in range(3, 8)], [300 + 2 * k for k in range(3, 8)]
    ours = [run("trpo_v2", k, v) for k, v in zip(range(3, 8), low_g)]
    gamma = [run("gamma0.9999_v2", k, v) for k, v in zip(range(3, 8), high_g)]
    peer = [run(reproduce.PEER, k, 320 + k) for k in range(3)]
    partial = report.swimmer_gamma_block(ours + gamma[1:] + peer, 3)
    assert "| TRPO, gamma 0.9999 (v2) | 4 of 5 |" in partial and "Welch" not in "".join(partial)
    whole = report.swimmer_gamma_block(ours + gamma + peer, 3)
    diff, low, high, p = report.welch(low_g, high_g)
    to_peer = report.welch([320, 321, 322], high_g)
    assert whole[3] == (f"| TRPO, gamma 0.9999 (v2) | `--gamma 0.9999` | 3-7 | "
                        f"{report.fmt_ci(high_g)} | 306, 308, 310, 312, 314 | "
                        f"+{diff:.0f} [{low:+.0f}, {high:+.0f}] | {report.fmt_p(p)} | "
                        f"{to_peer[0]:+.0f} [{to_peer[1]:+.0f}, {to_peer[2]:+.0f}] | "
                        f"{report.fmt_p(to_peer[3])} |")
    assert whole[2].startswith("| TRPO (v2) | (the v2 defaults) | 3-7 | 105 [")
    assert whole[4].startswith("| sb3-contrib TRPO (rl-zoo settings) | benchmarks/sb3_trpo.py | "
                               "0-2 |") and whole[4].endswith("|  |  |")


def test_the_pooled_table_holds_the_replications_seeds_back_until_it_is_complete():
    decl = json.loads(Path(reproduce.REPLICATION).read_text())

    def run(setting, seed, final):
        steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
        return plot.Run("Walker2d-v5", setting, seed, 1e6, False, steps,
                        np.full(3, float(final)), steps, np.full(3, 1.0))
    early = [run(s, k, 4000 + 100 * k + 50 * (s == "trpo")) for s in ("trpo", "start_p0.25")
             for k in range(3)]
    later = [run(s, k, 9000 + k) for s in ("trpo", "start_p0.25") for k in decl["seeds"]]
    partial = report.pooled_block(early + later[1:], 3)  # one replication run missing
    assert "| TRPO | 0-2 | 4150 [" in partial[2] and "| start_p0.25 | 0-2 | 4100 [" in partial[3]
    assert partial[-1].startswith("(The replication's seeds join")
    whole = report.pooled_block(early + later, 3)
    assert f"| TRPO | 0-2, {plot.seeds_text(decl['seeds'])} |" in whole[2]
    assert len(whole) == 4


def test_tianshous_metric_is_the_max_of_the_mean_curve_not_the_mean_of_the_maxima():
    steps = np.array([25e3, 50e3, 75e3])

    def run(seed, evals):
        return plot.Run("Ant-v5", "trpo", seed, 75e3, False, steps, np.array(evals, float),
                        steps, np.ones(3))
    assert report.best_mean_eval([run(0, [1, 3, 2]), run(1, [3, 1, 2])]) == "2"
    assert report.best_mean_eval([]) == ""


def test_the_aggregate_is_the_iqm_of_normalised_scores_with_a_stratified_bootstrap():
    point, low, high = report.iqm_interval({"a": np.array([1.0, 2, 3, 4]),
                                          "b": np.array([10.0, 20, 30, 40])})
    assert point == np.mean([3, 4, 10, 20]) and low < point < high
    # Resampled within each env, two constant envs keep their share: no spread at all (a
    # bootstrap over the pooled runs would mix them and spread).
    assert report.iqm_interval({"a": np.ones(3), "b": np.full(3, 2.0)}) == (1.5, 1.5, 1.5)
    assert math.isnan(report.iqm_interval({"a": np.ones(1), "b": np.ones(3)})[1])


def test_normalised_scores_put_random_at_0_and_the_peer_at_1_whatever_the_sign(tmp_path):
    (tmp_path / "random.json").write_text(json.dumps({"scores": {
        "Reacher-v5": -43.0, "Swimmer-v5": 0.0, "Hopper-v5": 20.0}}))

    def run(env, setting, seed, final):
        steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
        return plot.Run(env, setting, seed, 1e6, False, steps, np.full(3, float(final)),
                        steps, np.ones(3))
    runs = [run("Reacher-v5", reproduce.PEER, k, -5.0) for k in range(3)] + \
        [run("Reacher-v5", "trpo", k, v) for k, v in enumerate((-3.0, -4.0, -24.0))] + \
        [run("Swimmer-v5", reproduce.PEER, k, 40.0) for k in range(3)] + \
        [run("Swimmer-v5", "trpo", k, 80.0) for k in range(3)] + \
        [run("Hopper-v5", reproduce.PEER, k, 15.0) for k in range(3)] + \
        [run("Hopper-v5", "trpo", k, 900.0) for k in range(3)]  # the peer below random
    scores = plot.normalised_scores(runs, ["trpo"], 3, tmp_path / "random.json")["trpo"]
    # Reacher: better than the peer (-3, -4) scores above 1, worse (-24) below; a plain
    # division by the peer's -5 would give 0.6, 0.8 and 4.8
    assert np.allclose(scores["Reacher-v5"], [40 / 38, 39 / 38, 19 / 38])
    assert np.allclose(scores["Swimmer-v5"], 2.0) and "Hopper-v5" not in scores


def test_the_committed_random_scores_cover_the_suite_and_are_what_the_script_makes():
    from experiments import random_scores
    committed = json.loads(plot.RANDOM_SCORES.read_text())["scores"]
    assert list(committed) == list(reproduce.SUITE)
    returns, lengths = random_scores.random_returns("InvertedPendulum-v5")  # 100 short ones
    assert returns.mean() == committed["InvertedPendulum-v5"] and lengths.max() < 100


def test_the_defaults_rule_keeps_eligible_candidates_then_takes_the_highest_iqm(tmp_path):
    decl = {**json.loads(Path(reproduce.DEFAULTS).read_text()), "envs": ["A-v5", "B-v5"],
            "candidates": {"big": ["--x", "1"], "same": ["--y", "2", "--z", "3"],
                           "safe": ["--y", "1"]}}  # "same" first: the tie is not file order
    (tmp_path / "decl.json").write_text(json.dumps(decl))

    def run(env, setting, seed, final, in_progress=False):
        steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
        return plot.Run(env, setting, seed, 1e6, in_progress, steps, np.full(3, float(final)),
                        steps, np.ones(3))
    finals = {"trpo": (1000, 100), "sb3_trpo": (1000, 100),  # v1 as good as the peer
              "big": (3000, 85),  # far better on A; on B below v1 by 15, more than its noise
              "safe": (1500, 100), "same": (1500, 100)}  # a tie: the fewer changes wins
    runs = [run(env, s, k, v + 10 * k) for s, (a, b) in finals.items()
            for env, v in (("A-v5", a), ("B-v5", b)) for k in range(3)]
    # The noise is over every v1 run (here also seed 9, of no group), the means over 0-2.
    runs += [run("A-v5", "trpo", 9, 1010), run("B-v5", "trpo", 9, 110)]
    envs, rows, noise, peer, choice, missing = report.defaults_rule(runs, tmp_path / "decl.json",
                                                                  recorded="")
    assert envs == ["A-v5", "B-v5"] and missing == 0 and peer["B-v5"] == 110
    assert noise == {"A-v5": np.std([1000, 1010, 1020, 1010], ddof=1)} | {
        "B-v5": np.std([100, 110, 120, 110], ddof=1)}  # 8.2: "big" on B is 15 below
    eligible = {s: ok for s, _, _, ok, _ in rows}
    assert eligible == {"trpo": True, "big": False, "safe": True, "same": True}
    assert choice == "safe"  # not big (highest IQM, not eligible), nor same (more changes)
    iqm = {s: q for s, _, _, _, q in rows}
    assert math.isclose(iqm["trpo"], 1.0, rel_tol=0.02) and iqm["big"] > iqm["safe"]
    # One run still training: the rule does not choose yet.
    # Exactly one noise below v1 is still eligible; a recorded noise replaces the computed.
    (tmp_path / "rec.json").write_text(json.dumps({"noise": {"A-v5": {"sd": 10.0},
                                                             "B-v5": {"sd": 15.0}}}))
    rows = report.defaults_rule(runs, tmp_path / "decl.json", recorded=tmp_path / "rec.json")[1]
    assert {s: ok for s, _, _, ok, _ in rows}["big"]
    # One run still training: the rule does not choose yet.
    runs[-3] = run("B-v5", "same", 2, 120, in_progress=True)  # the last of the grid
    assert report.defaults_rule(runs, tmp_path / "decl.json", recorded="")[4:] == (None, 1)


def test_the_defaults_are_the_committed_rules_choice():
    runs = [r for r in plot.load_runs(Path(HERE, "results"))
            if not r.in_progress]
    choice = report.defaults_rule(runs)[4]
    record = Path(reproduce.DEFAULTS_CHOICE)
    if not record.exists():  # before the rule has chosen, only the study's set exists
        assert list(trpo_ou.DEFAULTS) == ["v1"] and trpo_ou.Config.defaults == "v1"
        return
    assert choice == json.loads(record.read_text())["choice"]  # the record, still the rule's
    flags = [] if choice == "trpo" else reproduce.flags_of(choice)
    newest = trpo_ou.Config().defaults
    chosen = trpo_ou.config_of(vars(trpo_ou.build_parser().parse_args(
        ["--defaults", "v1", *flags])))
    assert dataclasses.replace(chosen, defaults=newest) == trpo_ou.Config()


def test_a_v2_setting_runs_its_flags_at_the_v2_defaults_once_they_exist(tmp_path, monkeypatch):
    cmd = reproduce.command_of("Ant-v5", "start_p0.25_v2", 3, 1000, str(tmp_path))
    assert cmd[cmd.index("--defaults") + 1] == "v2"
    assert cmd[-3:] == ["--ou-start", "--warmup-prob", "0.25"]
    cmd = reproduce.command_of("Ant-v5", "start_p0.25", 3, 1000, str(tmp_path))
    assert cmd[cmd.index("--defaults") + 1] == "v1"
    assert {s for _, s, _ in reproduce.suite_ou()} == {"trpo_v2", "trpo_ou_v2", "start_p0.25_v2"}
    assert len(reproduce.suite_ou()) == 90 and len(reproduce.suite()) == 45
    assert reproduce.defaults_missing(["trpo", "start_p0.25", reproduce.PEER]) is None
    monkeypatch.setattr(trpo_ou, "DEFAULTS", {"v1": {}})
    assert "has no defaults v2 yet" in reproduce.defaults_missing(["trpo", "trpo_v2"])
    monkeypatch.setattr(trpo_ou, "DEFAULTS", {"v1": {}, "v2": {}})
    assert reproduce.defaults_missing(["trpo_v2"]) is None


@pytest.mark.filterwarnings("ignore:Precision loss")  # scipy, on the side without spread
def test_the_suite_ou_holm_table_waits_for_every_run_then_tests_all_twelve(tmp_path):
    decl = json.loads(Path(reproduce.SUITE_OU).read_text())
    (tmp_path / "decl.json").write_text(json.dumps(decl))

    def run(env, setting, seed, final):
        steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
        return plot.Run(env, setting, seed, 1e6, False, steps, np.full(3, float(final)),
                        steps, np.ones(3))
    shift = {"trpo_v2": 0, "trpo_ou_v2": -2000, "start_p0.25_v2": 30}
    runs = [run(env, s, k, 3000 + 100 * k + d) for env in decl["envs"]
            for s, d in shift.items() for k in decl["seeds"]]
    _, finals, tests = report.suite_ou_tests(runs[1:], tmp_path / "decl.json")
    assert tests is None and len(finals[decl["envs"][0], "trpo"]) == 4
    assert "4 of 5" in "\n".join(report.suite_ou_block(runs[1:], tmp_path / "decl.json"))
    _, _, tests = report.suite_ou_tests(runs, tmp_path / "decl.json")
    assert len(tests) == 12 and [t[:2] for t in tests[:2]] == [("Hopper-v5", "trpo_ou"),
                                                              ("Hopper-v5", "start_p0.25")]
    p = [t[5] for t in tests]
    assert np.allclose([t[6] for t in tests], report.holm(p)) and min(p) < 0.001
    assert {t[1]: t[7] for t in tests} == {"trpo_ou": "hurts", "start_p0.25": "level"}
    assert all(math.isclose(t[2], -2000 if t[1] == "trpo_ou" else 30) for t in tests)
    answer = report.ou_answer_block(runs, tmp_path / "decl.json")
    hopper = next(r for r in answer if r.startswith("| Hopper-v5 |"))
    assert hopper.startswith("| Hopper-v5 | **hurts**: -2000, Holm p < 0.001 | **level**: +30,")
    assert hopper.endswith("| - | - |")  # no v1 runs: no answer at v1, and no comparison
    # The study's answer at v1 beside it: on Walker2d-v5 the paper group (here: level)
    paper = report.cells_of(reproduce.paper())
    v1 = [run("Walker2d-v5", s, k, 4000 + 100 * (k % 3)) for s in ("trpo", "trpo_ou")
          for k in paper["Walker2d-v5", s]]
    answer = report.ou_answer_block(runs + v1, tmp_path / "decl.json")
    walker = next(r for r in answer if r.startswith("| Walker2d-v5 |"))
    assert "| **level**: +0, p 1.000 (paper group, 10 seeds) | - |" in walker
    assert answer[-1] == ("The answer differs between the v1 and v2 defaults for TRPO + OU on "
                          "Walker2d-v5 (level at v1, hurts at v2).")
    assert "Not yet: 89 of its 90" in report.ou_answer_block(runs[1:], tmp_path / "decl.json")[0]
    figure = tmp_path / "f.png"
    plot.plot_suite_ou(runs[1:], figure, tmp_path / "decl.json")  # not before all are in
    assert not figure.exists()
    plot.plot_suite_ou(runs, figure, tmp_path / "decl.json")
    assert figure.stat().st_size > 10_000
    # A comparison without spread on either side has no p: Holm still counts the family as
    # 12 (the declared size), not 11.
    flat = [run(env, s, k, 3000) if env == "Ant-v5" and s != "trpo_ou_v2" else r
            for r, (env, s, k) in zip(runs, ((r.env, r.setting, r.seed) for r in runs))]
    tests = report.suite_ou_tests(flat, tmp_path / "decl.json")[2]
    p = [t[5] for t in tests]
    assert sum(map(math.isnan, p)) == 1
    assert np.allclose([t[6] for t in tests], report.holm(p, family=12), equal_nan=True)
    assert not np.allclose([t[6] for t in tests], report.holm(p), equal_nan=True)


def test_the_suite_table_compares_v2_with_v1_and_the_peer():
    def run(env, setting, seed, final):
        steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
        return plot.Run(env, setting, seed, 1e6, False, steps, np.full(3, float(final)),
                        steps, np.ones(3))
    runs = [run("Swimmer-v5", "trpo_v2", k, 97 + k) for k in range(3, 8)] + \
        [run("Swimmer-v5", reproduce.PEER, k, 50 + 2 * k) for k in range(3)]
    row = next(line for line in report.suite_block(runs, 3) if line.startswith("| Swimmer-v5"))
    diff, low, high, p = report.welch([50, 52, 54], [100, 101, 102, 103, 104])
    assert f"| +50 [{low:+.0f}, {high:+.0f}] | {report.fmt_p(p)} |" in row and diff == 50
    assert "| 102 [100, 104] | 102 | 5 | not run yet | 0 |" in row
    assert "| 102 / - / 52 |" in row  # Tianshou's metric: v2 / v1 / peer
    # v2 against v1 on an env with both (v1's runs: seeds 0-2, the suite-v1 group's)
    hopper = [run("Hopper-v5", "trpo_v2", k, 3000 + 10 * k) for k in range(3, 8)] + \
        [run("Hopper-v5", "trpo", k, 2000 + 100 * k) for k in range(3)]
    row = next(line for line in report.suite_block(hopper, 3) if line.startswith("| Hopper-v5"))
    diff, low, high, p = report.welch([2000, 2100, 2200], [3030, 3040, 3050, 3060, 3070])
    assert (f"| 2100 [1852, 2348] | 3 | +950 [{low:+.0f}, {high:+.0f}] | {report.fmt_p(p)} "
            "| not run yet | 0 |  |  |") in row and diff == 950
    aggregate = "\n".join(report.aggregate_block(runs, 3))
    assert "| v2 | Swimmer-v5 | 5 |" in aggregate and "| v1 |" not in aggregate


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


def test_the_report_and_plot_refuse_empty_or_damaged_inputs_before_they_write(tmp_path,
                                                                            monkeypatch):
    root, results, figures = tmp_path / "root", tmp_path / "results", tmp_path / "figures"
    root.mkdir()  # a stand-in for the repository: --docs rewrites its README.md, not ours
    monkeypatch.setattr(report, "__file__", str(root / "experiments" / "report.py"))
    readme = "Prose.\n<!-- BEGIN replication -->\n| kept |\n<!-- END replication -->\n"
    (root / "README.md").write_text(readme)
    results.mkdir()
    with pytest.raises(SystemExit, match="^report.py: error: no finished run under .*: --docs "
                       "would empty every table of README.md and docs/$"):
        report.main(["--docs", "--results", str(results)])
    fake_run(results, "Walker2d-v5", "trpo", 0, 4000)
    monkeypatch.chdir(tmp_path)  # --results relative to where it runs, not to the repository
    damaged = tmp_path / "replication.json"
    damaged.write_text('{"env": "Walker2d-v5", ')
    monkeypatch.setattr(reproduce, "REPLICATION", str(damaged))
    with pytest.raises(SystemExit, match=f"^report.py: error: {damaged} is damaged: "):
        report.main(["--docs", "--results", "results"])
    assert (root / "README.md").read_text() == readme and os.listdir(results) == ["Walker2d-v5"]
    monkeypatch.undo()  # the committed replication.json, and back where the tests run
    monkeypatch.setattr(report, "__file__", str(root / "experiments" / "report.py"))
    monkeypatch.chdir(tmp_path)
    report.main(["--docs", "--results", "results"])  # ./results, not the repository's
    assert "| trpo | 0 of 30 |" in (root / "README.md").read_text()
    assert (results / "PROVENANCE.md").exists()
    with pytest.raises(SystemExit, match=r"^report.py: error: --docs writes the committed"):
        report.main(["--docs", "--last", "5"])  # the docs say 3; nothing is written
    (results / "start_states.csv").write_text("env,setting,starts\nWalker2d-v5,plain\n")
    with pytest.raises(SystemExit, match="^plot.py: error: .*start_states.csv is damaged"):
        plot.main(["--results", "results", "--figures", str(figures)])
    assert not figures.exists()  # refused before the first figure


def test_reproduce_names_a_damaged_declaration_in_one_line(tmp_path, monkeypatch):
    damaged = tmp_path / "suite_ou.json"
    damaged.write_bytes(b'{"envs": ["Hopper-v5"\xff')
    monkeypatch.setattr(reproduce, "SUITE_OU", str(damaged))
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--groups", "suite-ou", "--print-commands", "--results", str(tmp_path)])
    assert str(e.value).startswith(f"reproduce.py: error: {damaged} is damaged: ")
    assert "\n" not in str(e.value)


def test_plot_on_a_full_disk_is_one_line_and_keeps_the_old_files(tmp_path, monkeypatch):
    import matplotlib.figure
    figures, results = tmp_path / "figures", tmp_path / "results"
    figures.mkdir()
    results.mkdir()
    (figures / "fig2_gaussian_noise.png").write_bytes(b"the old figure")

    def full_disk(fig, f, **kw):
        f.write(b"half a png")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    with pytest.raises(SystemExit, match="^plot.py: error: no run with evaluations under"):
        plot.main(["--results", str(results), "--figures", str(figures)])  # writes nothing
    assert (figures / "fig2_gaussian_noise.png").read_bytes() == b"the old figure"
    with pytest.raises(SystemExit, match=r"^plot.py: error: --figures .* is not a folder$"):
        plot.main(["--results", str(results), "--figures", str(figures / "fig2_gaussian_noise.png")])
    monkeypatch.setattr(plot, "load_runs", lambda results: ["a run"])  # the figures come first
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full_disk)
    with pytest.raises(SystemExit) as e:
        plot.main(["--results", str(results), "--figures", str(figures)])
    assert str(e.value).startswith("plot.py: error: No space left on device")
    assert os.listdir(figures) == ["fig2_gaussian_noise.png"]  # no temporary, no half file
    assert (figures / "fig2_gaussian_noise.png").read_bytes() == b"the old figure"
    with pytest.raises(SystemExit, match=r"^plot.py: error: --results .* is not a folder"):
        plot.main(["--results", str(tmp_path / "none"), "--figures", str(figures)])


def test_the_defaults_table_says_what_changed_from_v1_and_why():
    import dataclasses as dc
    newest = {f.name: f.default for f in dc.fields(trpo_ou.Config)}
    rows = report.defaults_table({**newest, "log_std_init": -1.0}, {"log_std_init": 0.0}, "v2")
    assert rows[0].startswith("| setting | default (v2) | v1 (the study) |")
    row = next(r for r in rows if r.startswith("| `--log-std-init`"))
    why = json.loads(Path(reproduce.DEFAULTS).read_text())["why"]["cand_logstd-1"]
    assert row.startswith(f"| `--log-std-init` | -1.0 | 0.0 | {why} |")
    assert next(r for r in rows if r.startswith("| `--gamma`")).startswith(
        "| `--gamma` | 0.99 | the same |  |")
    assert any(r.startswith("| `--norm-obs / --no-norm-obs` | True |") for r in rows)
    assert f"| default ({trpo_ou.Config.defaults}) |" in report.defaults_table()[0]  # its own
    both = report.defaults_table({**newest, "log_std_init": -0.5, "vf_epochs": 20,
                                "vf_minibatch": 128},
                               {"log_std_init": 0.0, "vf_epochs": 10, "vf_minibatch": 256}, "v2")
    why = json.loads(Path(reproduce.DEFAULTS).read_text())["why"]
    changed = [r for r in both if f"| {why['cand_logstd-0.5_critic20x128']} |" in r]
    assert len(changed) == 3 and changed[1].startswith("| `--vf-epochs` | 20 | 10 |")


def study_only(source):
    """trpo_ou.py's ``source`` as it was before a second set of defaults (v1 alone), so that
    choose_defaults.apply can be tested on it after the switch as before."""
    from experiments import choose_defaults
    if "v2" not in trpo_ou.DEFAULTS:
        return source
    lines = source.splitlines(keepends=True)
    i = next(i for i, line in enumerate(lines) if line.startswith("DEFAULTS = "))
    lines[i - 2:i + 1] = [choose_defaults.NAMED + "  # v1: the study's settings (the paper "
                          "comparison, ablation, screening)\n"]
    for i, line in enumerate(lines):
        name = line.split(":")[0].strip()
        if line.startswith('    defaults: str = arg("v2",'):
            lines[i] = line.replace('arg("v2",', 'arg("v1",')
        elif name in trpo_ou.DEFAULTS["v1"] and line.startswith(f"    {name}: "):
            head, rest = line.split(" = arg(", 1)
            lines[i] = f"{head} = arg({trpo_ou.DEFAULTS['v1'][name]!r},{rest.split(',', 1)[1]}"
    return "".join(lines)


def test_the_switch_to_v2_is_what_choose_defaults_makes(tmp_path):
    record = Path(reproduce.DEFAULTS_CHOICE)
    if not record.exists():
        return  # before the choice: nothing switched yet
    from experiments import choose_defaults
    today = Path(trpo_ou.__file__).read_text()
    (tmp_path / "trpo_ou.py").write_text(study_only(today))
    choose_defaults.apply(json.loads(record.read_text())["flags"], str(tmp_path / "trpo_ou.py"))
    assert (tmp_path / "trpo_ou.py").read_text() == today  # the committed switch, exactly


def test_the_defaults_choice_is_recorded_once_and_only_when_complete(tmp_path, monkeypatch,
                                                                      capsys):
    from experiments import choose_defaults
    monkeypatch.setattr(reproduce, "DEFAULTS_CHOICE", str(tmp_path / "choice.json"))
    source = tmp_path / "code" / "trpo_ou.py"  # --write makes the choice its defaults
    source.parent.mkdir()
    source.write_text(study_only(Path(trpo_ou.__file__).read_text()))
    monkeypatch.setattr(choose_defaults, "TRPO_OU", str(source))
    with pytest.raises(SystemExit, match="runs of the rule have not finished"):
        choose_defaults.main(["--results", str(tmp_path), "--write"])  # no runs at all
    assert not (tmp_path / "choice.json").exists()
    monkeypatch.setattr(choose_defaults, "record",
                        lambda results: (0, {"choice": "trpo", "flags": []}))
    choose_defaults.main(["--results", str(tmp_path), "--write"])
    assert json.loads((tmp_path / "choice.json").read_text()) == {"choice": "trpo", "flags": []}
    assert capsys.readouterr().out.endswith("its defaults are v2, trpo (the v1 values); v1 "
                                            "stays as --defaults v1\n")
    assert 'DEFAULTS = {"v1": {}, "v2": {}}' in source.read_text()
    with pytest.raises(ValueError, match="already switched"):  # once only
        choose_defaults.apply([], str(source))
    source.write_text(study_only(Path(trpo_ou.__file__).read_text()))  # recorded, not made
    choose_defaults.main(["--results", str(tmp_path), "--write"])
    assert 'DEFAULTS = {"v1": {}, "v2": {}}' in source.read_text()
    source.write_text(study_only(Path(trpo_ou.__file__).read_text()))
    choose_defaults.apply(["--log-std-init", "-0.5", "--vf-epochs", "20"], str(source))
    spec = importlib.util.spec_from_file_location("switched", source)  # as Python reads it
    new = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(new)
    assert new.DEFAULTS == {"v1": {"log_std_init": 0.0, "vf_epochs": 10}, "v2": {}}
    assert (new.Config().defaults, new.Config().log_std_init) == ("v2", -0.5)
    assert new.Config().vf_epochs == 20 and new.Config().vf_minibatch == 256
    v1 = trpo_ou.config_of({"defaults": "v1"})
    assert new.config_of({"defaults": "v1"}).__dict__ == v1.__dict__
    changed = set(source.read_text().splitlines()) - set(
        study_only(Path(trpo_ou.__file__).read_text()).splitlines())
    assert len(changed) == 6  # the DEFAULTS line (and its comment), defaults, two fields
    monkeypatch.setattr(choose_defaults, "record", lambda results: (0, {"choice": "other"}))
    with pytest.raises(SystemExit, match="exists: the choice stands"):
        choose_defaults.main(["--results", str(tmp_path), "--write"])
    assert json.loads((tmp_path / "choice.json").read_text()) == {"choice": "trpo", "flags": []}
    with pytest.raises(SystemExit, match="is not a folder"):
        choose_defaults.main(["--results", str(tmp_path / "none")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["choice.json", "code"]  # no temporary
    assert [p.name for p in source.parent.iterdir()] == ["trpo_ou.py"]
    (tmp_path / "choice.json").unlink()  # lost after the switch: a new record is refused
    with pytest.raises(SystemExit, match="already has v2 defaults, but .*choice.json is missing"):
        choose_defaults.main(["--results", str(tmp_path), "--write"])
    assert not (tmp_path / "choice.json").exists()
    source.write_text(study_only(Path(trpo_ou.__file__).read_text()))  # before the switch

    def full(path, write, mode="w"):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(choose_defaults.trpo_ou, "atomic_write", full)
    with pytest.raises(SystemExit, match="No space left on device while writing .*nothing"):
        choose_defaults.main(["--results", str(tmp_path), "--write"])
