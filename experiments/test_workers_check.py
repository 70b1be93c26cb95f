"""Tests of the declared learning check of --workers (experiments/workers_check.json)."""

import json

import numpy as np

from experiments import reproduce, workers_check
from experiments.conftest import finished_run as finished


def test_the_declaration_states_its_power_and_matches_the_settings():
    with open(reproduce.WORKERS_CHECK) as f:
        decl = json.load(f)
    assert decl["seeds"] == [3, 4, 5, 6, 7] and decl["settings"] == {"w2": ["--workers", "2"]}
    assert {s: reproduce.SETTINGS[s] for s in decl["settings"]} == decl["settings"]
    power = decl["power"]["per_env"]
    assert set(power) == set(decl["envs"])
    for p in power.values():  # Holm's first step asks for more than alpha 0.05 does
        assert p["detectable_at_power_0.8_holm_first_step"] > \
            p["detectable_at_power_0.8_alpha_0.05"] > 0
    runs = reproduce.workers_check()
    assert len(runs) == 20 and {s for _, s, _ in runs} == {"trpo_v2", "w2_v2"}


def test_the_block_waits_for_every_run_then_gives_welch_and_holm():
    decl = reproduce.read_json(reproduce.WORKERS_CHECK)
    rng = np.random.default_rng(0)
    runs = []
    for env in decl["envs"]:
        for k in decl["seeds"]:
            base = 1000 + 50 * rng.standard_normal()
            other = 1000 + 50 * rng.standard_normal()
            runs += [finished(env, "trpo_v2", k, base),
                     finished(env, "w2_v2", k, other * (2 if env == "Hopper-v5" else 1))]
    waiting = workers_check.block(runs[1:])
    assert "| Walker2d-v5 | 4 of 5 | 5 of 5 |" in waiting and "once every run" in waiting[-1]
    lines = workers_check.block(runs)
    walker = next(line for line in lines if line.startswith("| Walker2d-v5 |")).split(" | ")
    hopper = next(line for line in lines if line.startswith("| Hopper-v5 |")).split(" | ")
    assert walker[6] == "level" and hopper[6] == "differs"  # twice the return: found
    assert hopper[4] == hopper[5] == "< 0.001" and walker[4] != "< 0.001"
