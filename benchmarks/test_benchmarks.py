"""Tests of the benchmark scripts: each refuses bad input in one line, before it measures.

The benchmarks themselves (speed, the peer's runs) are run by hand; their outputs are in
benchmarks/results/. Run:  python -m pytest -q benchmarks
"""
import importlib.util
import os

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


def load(script):
    """benchmarks/<script> as a module, as `python benchmarks/<script>` would import it."""
    spec = importlib.util.spec_from_file_location(script[:-3], os.path.join(HERE, script))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("script, argv, message", [
    ("throughput.py", ["--steps", "0"], "--steps must be at least 1, got 0"),
    ("throughput.py", ["--repeats", "0"], "--repeats must be at least 1, got 0"),
    ("throughput.py", ["--envs", "Walker2d-v5", "Nope-v5"], "unknown env 'Nope-v5'"),
    ("profile_iteration.py", ["--iterations", "0"], "--iterations must be at least"),
    ("sb3_trpo.py", ["--seed", "-1"], "--seed must be an integer in [0, 2^32 - 1]"),
    ("sb3_trpo.py", ["--total-steps", "x"], "argument --total-steps: invalid int"),
])
def test_the_benchmark_scripts_refuse_bad_input_in_one_line(script, argv, message, capsys):
    """Before any measurement or file: a typo costs a second, not a traceback minutes in."""
    try:
        code = load(script).main(argv)
        said = capsys.readouterr().err.strip()  # sb3_trpo.py returns its status
    except SystemExit as e:
        code, said = e.code, str(e.code)
    assert code and said.startswith(f"{script}: error: ") and message in said, said
    assert "\n" not in said
