"""Shared by the tests of experiments/: one finished run in memory, and the committed runs,
loaded once. (The helpers that make trpo_ou.py runs, tiny_config, run_main, read_rows,
TINY_FLAGS and fake_study_run, are test_trpo_ou.py's, which these tests import.)"""

from pathlib import Path

import numpy as np
import pytest

import plot


def finished_run(env, setting, seed, final, in_progress=False, curve=1.0):
    """A plot.Run of 1M steps: evaluations at 0 (of final x (2 curve - 1)) and its last
    three, at its end, of ``final`` (so its AUC is curve x final); training returns of 1."""
    steps = np.array([1e6 - 5e4, 1e6 - 2.5e4, 1e6])
    return plot.Run(env, setting, seed, 1e6, in_progress, np.array([0.0, *steps]),
                    np.array([final * (2 * curve - 1), final, final, final]), steps, np.ones(3))


@pytest.fixture(scope="session")
def committed_runs():
    """Every committed run of results/ (about 460), loaded once for the tests that read them
    all; a test must not change them."""
    return plot.load_runs(Path(__file__).resolve().parent.parent / "results")
