"""The formats of every table of the report and the docs blocks: a mean with its t-interval,
a p-value, a difference with its interval, a setting's flags, a markdown table, and the
table of a declared family's runs finished so far. Plain functions over numbers and lists."""

import math

from experiments import reproduce
from experiments.stats import welch
from plot import t_interval


def fmt_ci(values):
    """A mean and its 95% t-interval, '3000 [2500, 3500]'."""
    if len(values) == 0:
        return "no runs"
    return fmt_interval(*t_interval(values), spec=".0f")


def fmt_p(p):
    return "n/a" if math.isnan(p) else "< 0.001" if p < 0.001 else f"{p:.3f}"


def fmt_interval(value, low, high, spec="+.0f"):
    """A value and its interval, '+500 [+120, +880]' ('+500' where there is none): the one
    format of every table's intervals (``spec``: a difference's by default)."""
    return format(value, spec) + ("" if math.isnan(low) else
                                  f" [{format(low, spec)}, {format(high, spec)}]")


def fmt_diff(a, b):
    diff, low, high, p = welch(a, b)
    return fmt_interval(diff, low, high), fmt_p(p)


def flags_of_any(setting):
    """The setting's flags, None for one this checkout does not know."""
    try:
        return reproduce.flags_of(setting)
    except (KeyError, ValueError):
        return None


def flags_text(setting):
    if setting == reproduce.PEER:
        return "benchmarks/sb3_trpo.py"
    flags = flags_of_any(setting)
    return "?" if flags is None else f"`{' '.join(flags)}`" if flags else ""


def table(header, rows):
    """A markdown table: header cells, then one list of cells per row."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(str(c) for c in row) + " |" for row in rows)]


def progress_table(envs, arms, finished, n, name=str):
    """A declared family's runs finished so far: a row per env, a column per arm (its
    ``name``), "k of n" in each cell, from {(env, arm): the finished runs' scores}."""
    return table(["env", *(f"{name(a)}: runs finished" for a in arms)],
                 [[env, *(f"{len(finished[env, a])} of {n}" for a in arms)] for env in envs])
