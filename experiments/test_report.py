"""Tests of experiments/report.py (the results table, the README/docs blocks, the
statistics, provenance), of plot.py's figures of the study and its copy of the groups, and of
the study's choices (experiments/choose_confirmation.py, choose_defaults.py, power.py,
random_scores.py).

Run:  python -m pytest -q experiments/test_report.py
"""
import dataclasses
import errno
import functools
import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import plot
import trpo_ou
from experiments import (
    choose_confirmation,
    choose_defaults,
    colored_noise,
    declared,
    report,
    reproduce,
    stats,
    suite_blocks,
    tables,
    workers_check,
)
from experiments import figures as figures_py
from experiments.conftest import finished_run
from test_trpo_ou import fake_study_run as fake_run  # a run of the study's layout

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout
torch.set_num_threads(1)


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


# --------------------------------------------------------------- the study's statistics, choice
def test_welch_test_against_scipy():
    a, b = [4100, 4500, 3900, 4700, 4300], [60, 1300, 40, 90, 3800, 120]
    diff, low, high, p = stats.welch(a, b)
    # The sign is b - a (setting minus TRPO); p and interval are the Welch-Satterthwaite
    # formulas' values, computed once, so an argument swap or a pooled variance fails here.
    assert math.isclose(diff, np.mean(b) - np.mean(a))
    assert math.isclose(p, 0.0021576277174248544, rel_tol=1e-6)
    assert math.isclose(low, -4970.667888748443, rel_tol=1e-6)
    assert math.isclose(high, -1825.9987779182243, rel_tol=1e-6)


@pytest.mark.slow
def test_plot_builds_the_confirmation_table_and_figures(tmp_path, monkeypatch):
    results, figures = tmp_path / "results", tmp_path / "figures"
    trpo = [3600, 4200, 3900, 4600, 4200]  # mean 4,100, std 370: p about 0.02
    for k, final in zip(range(10, 15), trpo):  # the confirmation seeds of Walker2d-v5
        fake_run(results, "Walker2d-v5", "trpo", k, final)
        fake_run(results, "Walker2d-v5", "start_p0.25", k, trpo[(k + 2) % 5] + 700)
    fake_run(results, "Walker2d-v5", "rho0.5", 10, 900, total=2_000_000)  # still running
    drawn, save = {}, figures_py.save

    def kept(fig, path):  # what each figure draws, then the file as usual
        drawn[Path(path).name] = [(ax.get_title(), [line.get_label() for line in ax.lines],
                                   [c.get_offsets()[:, 1].tolist() for c in ax.collections
                                    if type(c).__name__ == "PathCollection"])
                                  for ax in fig.axes]
        save(fig, path)
    monkeypatch.setattr(figures_py, "save", kept)  # its strips
    monkeypatch.setattr(plot, "save", kept)  # its curves, plot.py's plot_curves
    figures_py.main(["--results", str(results), "--figures", str(figures)])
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
        assert (figures / name).exists()
    curves = drawn["confirmation_Walker2d-v5.png"][0]  # the eval panel: a line per setting
    assert [label for label in curves[1] if not label.startswith("_")] == [
        "TRPO (n=5)", "rho0.5 (n=1)", "start_p0.25 (n=5)"]
    strips = drawn["confirmation_final_Walker2d-v5.png"][0]  # a dot per seed's final eval
    assert strips[2][:2] == [trpo, [trpo[(k + 2) % 5] + 700 for k in range(10, 15)]]
    # a family whose every comparison has finished runs: no interim mark, no "so far"
    # (confirmation_tests keeps the finished runs itself)
    family = {"envs": ["Walker2d-v5"], "comparisons": [["start_p0.25", "trpo"]]}
    done = report.confirmation_tests(plot.load_runs(results), family)
    assert "over the 1 pre-declared comparisons" in done[-1] and "all are tested" in done[-1]
    assert not any("Interim" in line for line in done)


def test_holm_step_down():
    # sorted 0.01, 0.03, 0.04 -> 3 x 0.01, 2 x 0.03, max(1 x 0.04, 0.06); NaN stays out
    adjusted = stats.holm([0.04, 0.01, math.nan, 0.03])
    assert np.allclose(adjusted[[0, 1, 3]], [0.06, 0.03, 0.06]) and math.isnan(adjusted[2])
    assert np.allclose(stats.holm([0.01, 0.5]), [0.02, 0.5]) and stats.holm([0.6, 0.7]).max() == 1
    # a planned family of 4 with 2 tests run: the missing ones count as p = 1
    assert np.allclose(stats.holm([0.02, math.nan, 0.01], family=4)[[0, 2]], [0.06, 0.04])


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
    sampler, _ = trpo_ou.make_sampler(cfg, np.random.SeedSequence(0))
    assert (sampler.warmup.noise.sigma, sampler.explore.sigma) == (0.05, 0.5)


# ---- docs, provenance, statistics (issue 20)
@pytest.mark.committed
def test_committed_docs_tables_are_what_report_docs_writes(committed_runs):
    # Every block of README.md and docs/*.md, and results/PROVENANCE.md, as `python
    # experiments/report.py --docs` writes them from the committed results/: a table edited
    # by hand, or one left stale after new runs, fails here.
    changed = report.refresh_docs(HERE, write=False, runs=committed_runs)
    assert not changed, ("stale, run python experiments/report.py --docs: "
                         f"{[str(p) for p in changed]}")


@pytest.mark.committed
def test_the_declared_tests_score_as_declared_whatever_last_the_runs_were_loaded_with(
        committed_runs):
    # report.py --last 5 and figures.py --last 5 load every run's final over its last 5
    # evaluations; each declared family's test still scores the last 3, as declared.
    at_five = [dataclasses.replace(r, final=None, last_evals=5) for r in committed_runs]
    assert any(a.final != b.final for a, b in zip(at_five, committed_runs))  # rescored
    for key in ("replication", "suite-ou"):
        assert report.section_lines(at_five, key, {}, {}) == \
            report.section_lines(committed_runs, key, {}, {}), key
    for blocks in (colored_noise.block, workers_check.block):
        assert blocks(at_five) == blocks(committed_runs)
    assert figures_py.suite_ou_finals(at_five, reproduce.read_json(reproduce.SUITE_OU)) == \
        figures_py.suite_ou_finals(committed_runs, reproduce.read_json(reproduce.SUITE_OU))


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


def test_the_replication_reports_its_test_only_when_every_run_has_finished(tmp_path,
                                                                          monkeypatch):
    decl = {**json.loads(Path(reproduce.REPLICATION).read_text()), "seeds": [0, 1, 2]}
    (tmp_path / "decl.json").write_text(json.dumps(decl))

    run = functools.partial(finished_run, "Walker2d-v5")  # (setting, seed, final)
    base, other = [run("trpo", k, v) for k, v in enumerate((4000, 4200, 3800))], \
        [run("start_p0.25", k, v) for k, v in enumerate((4500, 4700, 4300))]
    partial = "\n".join(report.replication_block(base + other[:2], tmp_path / "decl.json"))
    assert "| start_p0.25 | 2 of 3 |" in partial and "Welch 95% CI]" not in partial
    going = other[:2] + [dataclasses.replace(other[2], in_progress=True)]  # not finished yet
    partial = "\n".join(report.replication_block(base + going, tmp_path / "decl.json"))
    assert "| start_p0.25 | 2 of 3 |" in partial and "Welch 95% CI]" not in partial
    whole = "\n".join(report.replication_block(base + other, tmp_path / "decl.json"))
    diff, low, high, p = stats.welch([4000, 4200, 3800], [4500, 4700, 4300])
    assert f"| +500 [{low:+.0f}, {high:+.0f}] | {p:.3f} |" in whole and diff == 500
    assert "| trpo | 3 | 4000 [" in whole and "| 4000 | 200 | 3/3 |  |  |" in whole  # std ddof 1
    figure = tmp_path / "f.png"
    figures_py.plot_replication(base + going, figure, tmp_path / "decl.json")  # not before all
    assert not figure.exists()
    drawn = []
    monkeypatch.setattr(figures_py, "save", lambda fig, path: drawn.append(fig))
    figures_py.plot_replication(base + other, figure, tmp_path / "decl.json")
    final_ax = drawn[0].axes[0]  # what is drawn: a dot per seed, then each side's mean
    dots = [c.get_offsets()[:, 1].tolist() for c in final_ax.collections
            if type(c).__name__ == "PathCollection"]  # the scatters, not the error bars
    assert dots == [[4000, 4200, 3800], [4500, 4700, 4300]]
    means = [line.get_ydata()[0] for line in final_ax.lines if line.get_marker() == "D"]
    assert means == [4000, 4500]
    assert [t.get_text() for t in drawn[0].axes[1].get_xticklabels()] == [
        "TRPO (n=3)", "start_p0.25 (n=3)"]
    plot.pyplot().close(drawn[0])


def test_the_swimmer_gamma_diagnostic_compares_each_side_with_ours_at_gamma_099():
    run = functools.partial(finished_run, "Swimmer-v5")  # (setting, seed, final)
    low_g, high_g = [100 + k for k in range(3, 8)], [300 + 2 * k for k in range(3, 8)]
    ours = [run("trpo_v2", k, v) for k, v in zip(range(3, 8), low_g)]
    gamma = [run("gamma0.9999_v2", k, v) for k, v in zip(range(3, 8), high_g)]
    peer = [run(reproduce.PEER, k, 320 + k) for k in range(3)]
    partial = report.swimmer_gamma_block(ours + gamma[1:] + peer)
    assert "| TRPO, gamma 0.9999 (v2) | 4 of 5 |" in partial and "Welch" not in "".join(partial)
    whole = report.swimmer_gamma_block(ours + gamma + peer)
    diff, low, high, p = stats.welch(low_g, high_g)
    to_peer = stats.welch([320, 321, 322], high_g)
    assert whole[3] == (f"| TRPO, gamma 0.9999 (v2) | `--gamma 0.9999` | 3-7 | "
                        f"{report.fmt_ci(high_g)} | 306, 308, 310, 312, 314 | "
                        f"+{diff:.0f} [{low:+.0f}, {high:+.0f}] | {tables.fmt_p(p)} | "
                        f"{to_peer[0]:+.0f} [{to_peer[1]:+.0f}, {to_peer[2]:+.0f}] | "
                        f"{tables.fmt_p(to_peer[3])} |")
    assert whole[2].startswith("| TRPO (v2) | (the v2 defaults) | 3-7 | 105 [")
    assert whole[4].startswith("| sb3-contrib TRPO (rl-zoo settings) | benchmarks/sb3_trpo.py | "
                               "0-2 |") and whole[4].endswith("|  |  |")


def test_the_pooled_table_holds_the_replications_seeds_back_until_it_is_complete():
    decl = json.loads(Path(reproduce.REPLICATION).read_text())

    run = functools.partial(finished_run, "Walker2d-v5")  # (setting, seed, final)
    early = [run(s, k, 4000 + 100 * k + 50 * (s == "trpo")) for s in ("trpo", "start_p0.25")
             for k in range(3)]
    later = [run(s, k, 9000 + k) for s in ("trpo", "start_p0.25") for k in decl["seeds"]]
    partial = report.pooled_block(early + later[1:])  # one replication run missing
    assert "| TRPO | 0-2 | 4150 [" in partial[2] and "| start_p0.25 | 0-2 | 4100 [" in partial[3]
    assert partial[-1].startswith("(The replication's seeds join")
    whole = report.pooled_block(early + later)
    assert f"| TRPO | 0-2, {plot.seeds_text(decl['seeds'])} |" in whole[2]
    assert len(whole) == 4


def test_tianshous_metric_is_the_max_of_the_mean_curve_not_the_mean_of_the_maxima():
    steps = np.array([25e3, 50e3, 75e3])

    def run(seed, evals):
        return plot.Run("Ant-v5", "trpo", seed, 75e3, False, steps, np.array(evals, float),
                        steps, np.ones(3))
    assert suite_blocks.best_mean_eval([run(0, [1, 3, 2]), run(1, [3, 1, 2])]) == "2"
    assert suite_blocks.best_mean_eval([]) == ""


def test_the_aggregate_is_the_iqm_of_normalised_scores_with_a_stratified_bootstrap():
    point, low, high = suite_blocks.iqm_interval({"a": np.array([1.0, 2, 3, 4]),
                                          "b": np.array([10.0, 20, 30, 40])})
    assert point == np.mean([3, 4, 10, 20]) and low < point < high
    # Resampled within each env, two constant envs keep their share: no spread at all (a
    # bootstrap over the pooled runs would mix them and spread).
    assert suite_blocks.iqm_interval({"a": np.ones(3), "b": np.full(3, 2.0)}) == (1.5, 1.5, 1.5)
    assert math.isnan(suite_blocks.iqm_interval({"a": np.ones(1), "b": np.ones(3)})[1])


def test_normalised_scores_put_random_at_0_and_the_peer_at_1_whatever_the_sign(tmp_path):
    (tmp_path / "random.json").write_text(json.dumps({"scores": {
        "Reacher-v5": -43.0, "Swimmer-v5": 0.0, "Hopper-v5": 20.0}}))

    run = finished_run
    runs = [run("Reacher-v5", reproduce.PEER, k, -5.0) for k in range(3)] + \
        [run("Reacher-v5", "trpo", k, v) for k, v in enumerate((-3.0, -4.0, -24.0))] + \
        [run("Swimmer-v5", reproduce.PEER, k, 40.0) for k in range(3)] + \
        [run("Swimmer-v5", "trpo", k, 80.0) for k in range(3)] + \
        [run("Hopper-v5", reproduce.PEER, k, 15.0) for k in range(3)] + \
        [run("Hopper-v5", "trpo", k, 900.0) for k in range(3)]  # the peer below random
    scores = figures_py.normalised_scores(runs, ["trpo"], tmp_path / "random.json")["trpo"]
    # Reacher: better than the peer (-3, -4) scores above 1, worse (-24) below; a plain
    # division by the peer's -5 would give 0.6, 0.8 and 4.8
    assert np.allclose(scores["Reacher-v5"], [40 / 38, 39 / 38, 19 / 38])
    assert np.allclose(scores["Swimmer-v5"], 2.0) and "Hopper-v5" not in scores


@pytest.mark.committed
def test_the_committed_random_scores_cover_the_suite_and_are_what_the_script_makes():
    from experiments import random_scores
    committed = json.loads(figures_py.RANDOM_SCORES.read_text())["scores"]
    assert list(committed) == list(reproduce.SUITE)
    returns, lengths = random_scores.random_returns("InvertedPendulum-v5")  # 100 short ones
    assert returns.mean() == committed["InvertedPendulum-v5"] and lengths.max() < 100


def test_the_defaults_rule_keeps_eligible_candidates_then_takes_the_highest_iqm(tmp_path):
    decl = {**json.loads(Path(reproduce.DEFAULTS).read_text()), "envs": ["A-v5", "B-v5"],
            "candidates": {"big": ["--x", "1"], "same": ["--y", "2", "--z", "3"],
                           "safe": ["--y", "1"]}}  # "same" first: the tie is not file order
    (tmp_path / "decl.json").write_text(json.dumps(decl))

    run = finished_run
    finals = {"trpo": (1000, 100), "sb3_trpo": (1000, 100),  # v1 as good as the peer
              "big": (3000, 85),  # far better on A; on B below v1 by 15, more than its noise
              "safe": (1500, 100), "same": (1500, 100)}  # a tie: the fewer changes wins
    runs = [run(env, s, k, v + 10 * k) for s, (a, b) in finals.items()
            for env, v in (("A-v5", a), ("B-v5", b)) for k in range(3)]
    # The noise is over every v1 run (here also seed 9, of no group), the means over 0-2.
    runs += [run("A-v5", "trpo", 9, 1010), run("B-v5", "trpo", 9, 110)]
    envs, rows, noise, peer, choice, missing = choose_defaults.defaults_rule(runs, tmp_path / "decl.json",
                                                                  recorded="")
    assert envs == ["A-v5", "B-v5"] and missing == 0 and peer["B-v5"] == 110
    assert noise == {"A-v5": np.std([1000, 1010, 1020, 1010], ddof=1)} | {
        "B-v5": np.std([100, 110, 120, 110], ddof=1)}  # 8.2: "big" on B is 15 below
    eligible = {s: ok for s, _, _, ok, _ in rows}
    assert eligible == {"trpo": True, "big": False, "safe": True, "same": True}
    assert choice == "safe"  # not big (highest IQM, not eligible), nor same (more changes)
    iqm = {s: q for s, _, _, _, q in rows}
    assert math.isclose(iqm["trpo"], 1.0, rel_tol=0.02) and iqm["big"] > iqm["safe"]
    # Exactly one noise below v1 is still eligible; a recorded noise replaces the computed.
    (tmp_path / "rec.json").write_text(json.dumps({"noise": {"A-v5": {"sd": 10.0},
                                                             "B-v5": {"sd": 15.0}}}))
    rows = choose_defaults.defaults_rule(runs, tmp_path / "decl.json", recorded=tmp_path / "rec.json")[1]
    assert {s: ok for s, _, _, ok, _ in rows}["big"]
    # One run still training: the rule does not choose yet.
    runs[-3] = run("B-v5", "same", 2, 120, in_progress=True)  # the last of the grid
    assert choose_defaults.defaults_rule(runs, tmp_path / "decl.json", recorded="")[4:] == (None, 1)


@pytest.mark.committed
def test_the_defaults_are_the_committed_rules_choice(committed_runs):
    runs = [r for r in committed_runs if not r.in_progress]
    choice = choose_defaults.defaults_rule(runs)[4]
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


@pytest.mark.filterwarnings("ignore:Precision loss")  # scipy, on the side without spread
def test_the_suite_ou_holm_table_waits_for_every_run_then_tests_all_twelve(tmp_path,
                                                                           monkeypatch):
    decl = json.loads(Path(reproduce.SUITE_OU).read_text())
    (tmp_path / "decl.json").write_text(json.dumps(decl))

    run = finished_run
    shift = {"trpo_v2": 0, "trpo_ou_v2": -2000, "start_p0.25_v2": 30}
    runs = [run(env, s, k, 3000 + 100 * k + d) for env in decl["envs"]
            for s, d in shift.items() for k in decl["seeds"]]
    _, finals, tests = declared.suite_ou_tests(runs[1:], tmp_path / "decl.json")
    assert tests is None and len(finals[decl["envs"][0], "trpo"]) == 4
    assert "4 of 5" in "\n".join(report.suite_ou_block(runs[1:], tmp_path / "decl.json"))
    _, _, tests = declared.suite_ou_tests(runs, tmp_path / "decl.json")
    assert len(tests) == 12 and [t[:2] for t in tests[:2]] == [("Hopper-v5", "trpo_ou"),
                                                              ("Hopper-v5", "start_p0.25")]
    p = [t[5] for t in tests]
    assert np.allclose([t[6] for t in tests], stats.holm(p)) and min(p) < 0.001
    assert {t[1]: t[7] for t in tests} == {"trpo_ou": "hurts", "start_p0.25": "level"}
    assert all(math.isclose(t[2], -2000 if t[1] == "trpo_ou" else 30) for t in tests)
    answer = report.ou_answer_block(runs, tmp_path / "decl.json")
    hopper = next(r for r in answer if r.startswith("| Hopper-v5 |"))
    assert hopper.startswith("| Hopper-v5 | **hurts**: -2000, Holm p < 0.001 | **level**: +30,")
    assert hopper.endswith("| - | - |")  # no v1 runs: no answer at v1, and no comparison
    # The study's answer at v1 beside it: on Walker2d-v5 the paper group (here: level)
    paper = report.cells_of(reproduce.group("paper"))
    v1 = [run("Walker2d-v5", s, k, 4000 + 100 * (k % 3)) for s in ("trpo", "trpo_ou")
          for k in paper["Walker2d-v5", s]]
    answer = report.ou_answer_block(runs + v1, tmp_path / "decl.json")
    walker = next(r for r in answer if r.startswith("| Walker2d-v5 |"))
    assert "| **level**: +0, p 1.000 (paper group, 10 seeds) | - |" in walker
    assert answer[-1] == ("The answer differs between the v1 and v2 defaults for TRPO + OU on "
                          "Walker2d-v5 (level at v1, hurts at v2).")
    assert "Not yet: 89 of its 90" in report.ou_answer_block(runs[1:], tmp_path / "decl.json")[0]
    figure = tmp_path / "f.png"
    figures_py.plot_suite_ou(runs[1:], figure, tmp_path / "decl.json")  # not before all are in
    assert not figure.exists()
    drawn = []
    monkeypatch.setattr(figures_py, "save", lambda fig, path: drawn.append(fig))
    figures_py.plot_suite_ou(runs, figure, tmp_path / "decl.json")
    hopper = drawn[0].axes[0]  # what is drawn: a line per seed through its three finals
    assert hopper.get_title() == "Hopper-v5"
    seed_lines = [line.get_ydata().tolist() for line in hopper.lines[-len(decl["seeds"]):]]
    assert seed_lines[0] == [3000 + 100 * decl["seeds"][0] + d for d in shift.values()]
    assert [t.get_text().split("\n")[1] for t in hopper.get_xticklabels()] == ["(n=5)"] * 3
    plot.pyplot().close(drawn[0])
    # A comparison without spread on either side has no p: Holm still counts the family as
    # 12 (the declared size), not 11.
    flat = [run(env, s, k, 3000) if env == "Ant-v5" and s != "trpo_ou_v2" else r
            for r, (env, s, k) in zip(runs, ((r.env, r.setting, r.seed) for r in runs))]
    tests = declared.suite_ou_tests(flat, tmp_path / "decl.json")[2]
    p = [t[5] for t in tests]
    assert sum(map(math.isnan, p)) == 1
    assert np.allclose([t[6] for t in tests], stats.holm(p, family=12), equal_nan=True)
    assert not np.allclose([t[6] for t in tests], stats.holm(p), equal_nan=True)


def test_the_suite_table_compares_v2_with_v1_and_the_peer():
    run = finished_run
    runs = [run("Swimmer-v5", "trpo_v2", k, 97 + k) for k in range(3, 8)] + \
        [run("Swimmer-v5", reproduce.PEER, k, 50 + 2 * k) for k in range(3)]
    row = next(line for line in report.suite_block(runs) if line.startswith("| Swimmer-v5"))
    diff, low, high, p = stats.welch([50, 52, 54], [100, 101, 102, 103, 104])
    assert f"| +50 [{low:+.0f}, {high:+.0f}] | {tables.fmt_p(p)} |" in row and diff == 50
    assert "| 102 [100, 104] | 102 | 5 | not run yet | 0 |" in row
    assert "| 102 / - / 52 |" in row  # Tianshou's metric: v2 / v1 / peer
    # v2 against v1 on an env with both (v1's runs: seeds 0-2, the suite-v1 group's)
    hopper = [run("Hopper-v5", "trpo_v2", k, 3000 + 10 * k) for k in range(3, 8)] + \
        [run("Hopper-v5", "trpo", k, 2000 + 100 * k) for k in range(3)]
    row = next(line for line in report.suite_block(hopper) if line.startswith("| Hopper-v5"))
    diff, low, high, p = stats.welch([2000, 2100, 2200], [3030, 3040, 3050, 3060, 3070])
    assert (f"| 2100 [1852, 2348] | 3 | +950 [{low:+.0f}, {high:+.0f}] | {tables.fmt_p(p)} "
            "| not run yet | 0 |  |  |") in row and diff == 950
    aggregate = "\n".join(report.aggregate_block(runs))
    assert "| v2 | Swimmer-v5 | 5 |" in aggregate and "| v1 |" not in aggregate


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
    with pytest.raises(SystemExit, match="^report.py: error: replication.json is damaged: "):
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
    with pytest.raises(SystemExit, match="^figures.py: error: .*start_states.csv is damaged"):
        figures_py.main(["--results", "results", "--figures", str(figures)])
    assert not figures.exists()  # refused before the first figure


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


def test_the_switch_to_v2_is_what_choose_defaults_makes(tmp_path):
    record = Path(reproduce.DEFAULTS_CHOICE)
    assert record.exists()  # the choice is committed: v2 is its switch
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


# ---- the groups as data (experiments/groups.json), and plot.py's t quantiles
def test_the_groups_are_data_in_one_place_and_each_declared_one_names_its_file():
    study = reproduce.STUDY
    assert reproduce.GROUPS == list(study["groups"]) and set(reproduce.DECLARED) == {
        name for name, g in study["groups"].items() if "declared" in g}
    files = {"confirm": reproduce.CONFIRMATION, "replication": reproduce.REPLICATION,
             "defaults": reproduce.DEFAULTS, "suite-ou": reproduce.SUITE_OU,
             "colored-noise": reproduce.COLORED_NOISE, "workers-check": reproduce.WORKERS_CHECK}
    assert {n: study["groups"][n]["declared"] for n in files} == {
        n: os.path.basename(f) for n, f in files.items()}
    assert all(s in reproduce.SETTINGS for s in reproduce.SCREEN)  # every name runs
    assert all(g in study["groups"] for sec in study["sections"]  # sections name groups
               for g in sec["groups"] + [r["group"] for r in sec.get("refs", []) if "group" in r])
    # the cells of a plain group: envs x settings x seeds, a name standing for a list
    assert reproduce.group("ablation")[:6] == [("Walker2d-v5", "trpo_ou_start", k)
                                               for k in range(5)] + [("Walker2d-v5",
                                                                      "trpo_ou_explore", 0)]
    assert len(reproduce.group("paper")) == 30 and len(reproduce.group("suite")) == 45
    assert (plot.PEER, plot.V2, plot.STUDY_STEPS) == (reproduce.PEER, reproduce.V2,
                                                      reproduce.TOTAL_STEPS)


def test_plots_t_quantiles_are_scipys():
    from scipy import stats
    assert plot.T975 == tuple(float(stats.t.ppf(0.975, df)) for df in range(1, 61))
    assert plot.Z975 == float(stats.norm.ppf(0.975))
    for df in (61, 80, 200, 10**4):  # beyond the table: the Cornish-Fisher expansion
        assert math.isclose(plot.t975(df), stats.t.ppf(0.975, df), rel_tol=1e-9)
    values = np.array([[1.0, 5.0], [2.0, 3.0], [4.0, 4.5]])
    _, low, high = plot.t_interval(values)
    interval = stats.t.interval(0.95, 2, loc=values.mean(0), scale=stats.sem(values))
    assert np.allclose([low, high], interval, rtol=1e-12)


def test_plot_imports_neither_experiments_nor_scipy():
    # Imports run one way (experiments/ -> plot.py -> trpo_ou.py), and plot.py needs only
    # requirements.txt; reading a run imports no matplotlib (experiments/'s commands that only
    # read, reproduce.py's among them, start without it).
    code = ("import sys, tempfile, plot; plot.load_run_dirs(['results/Hopper-v5/trpo_v2/seed3']);"
            " print('matplotlib' in sys.modules); plot.plot_colored_noise(tempfile.mkdtemp() + "
            "'/c.png', steps=64, spectra=4); "
            "print(sorted({m.split('.')[0] for m in sys.modules} "
            "& {'experiments', 'scipy', 'torch', 'trpo_ou'}))")  # a figure written, too
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=HERE,
                         check=True)
    lines = out.stdout.splitlines()
    assert lines[0] == "False" and lines[-1] == "[]", (lines, out.stderr)
