"""Bounds of the numbers a user gives rkbcal, in one place.

The command line declares its options with these bounds (``click.IntRange``), and the
library functions check them again with :func:`check_int` / :func:`check_seed`, so a
script calling the stages directly gets the same one-line refusal as the CLI.

* ``MAX_SEED``: a run's seed picks the primes numbered 3 x seed .. 3 x seed + 2 above
  10000 for LIGGGHTS (``deck.seed_primes``), found by a sieve that grows with the seed;
  100000 keeps that sieve well under a second. Retries add 1000 x attempt, and every
  seed a run gets, retries included, must stay within the bound.
* ``MAX_REPEATS`` / ``MAX_MPI_RANKS``: the case's ``run.repeats`` and ``run.mpi_ranks``
  ranges, also those of ``--repeats`` and ``--mpi``.
* ``MIN_TIMEOUT`` / ``MAX_TIMEOUT``: the case's ``run.timeout`` and ``--timeout`` (seconds, wall
  clock; the engine's wait cannot take an unbounded limit).
* ``MAX_JOBS``: ``--jobs``, concurrent simulations (a thread each).
* ``MAX_ENGINE_STEPS`` / ``MAX_DUMPS``: time steps of one run, dump files of one run.
* ``MAX_ASCENT_STEP``: ``--step``, the ascent's coded move per step.
* ``MAX_SPREAD``: ``rkbcal lab --spread``, in standard deviations; ``MAX_TOLERANCE_DEG``:
  ``rkbcal study --tolerance-deg`` (an angle).
* ``MAX_VIEWS``: side views of ``rkbcal angle --views`` (one every 0.05 deg at most).
* ``MAX_POPULATION`` / ``MAX_ITERATIONS`` / ``MAX_OPT_SEEDS``: ``rkbcal optimize``.
"""

from __future__ import annotations

from .errors import InputError

MAX_SEED = 100_000
MAX_REPEATS = 1000
MAX_MPI_RANKS = 4096
MIN_TIMEOUT = 1.0  # s
MAX_TIMEOUT = 1e7  # s: more than 100 days of wall clock
MAX_JOBS = 10_000
MAX_ENGINE_STEPS = 1e12  # time steps of one run: beyond it the run would never end (and int() of inf fails)
MAX_DUMPS = 100_000  # intermediate dumps of one run, a file each
MAX_ASCENT_STEP = 10.0  # coded units: five Plackett-Burman ranges per step
MAX_SPREAD = 10.0  # standard deviations
MAX_TOLERANCE_DEG = 90.0
MAX_RETRIES = 10
MAX_CENTER_POINTS = 100
MAX_STEPS = 1000  # points on an ascent path
MAX_BUDGET = 10_000  # DEM runs of `rkbcal calibrate`
MAX_VIEWS = 3600
MIN_POPULATION = 4
MAX_POPULATION = 1000
MAX_ITERATIONS = 100_000
MAX_OPT_SEEDS = 100


def check_int(
    value, lo: int | None, hi: int | None, *, field: str, file: str | None = None, what: str = "an integer"
) -> int:
    """``value`` as an int in [lo, hi]; InputError naming the field, the value and the range."""
    rng = f"{lo if lo is not None else '-inf'}..{hi if hi is not None else 'inf'}"
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            try:
                import numpy as np

                if isinstance(value, np.integer):
                    value = int(value)
            except ImportError:  # pragma: no cover
                pass
    if isinstance(value, bool) or not isinstance(value, int):
        from .util import shown

        raise InputError(f"value {shown(value)} is not {what}; allowed: {what} in {rng}", file=file, field=field)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise InputError(f"value {value} is out of range; allowed: {what} in {rng}", file=file, field=field)
    return value


def check_seed(seed, *, field: str = "seed", file: str | None = None) -> int:
    """A run's seed: an integer in 0..MAX_SEED (see the module docstring)."""
    return check_int(seed, 0, MAX_SEED, field=field, file=file, what="a seed")


def check_float(
    value,
    lo: float | None,
    hi: float | None,
    *,
    field: str,
    file: str | None = None,
    lo_open: bool = False,
    what: str = "a number",
    unit: str = "",
) -> float:
    """``value`` as a finite float in [lo, hi] ((lo, hi] with ``lo_open``); InputError naming the field."""
    import math

    from .util import shown

    rng = f"{'(' if lo_open else '['}{lo if lo is not None else '-inf':g}, {hi if hi is not None else 'inf':g}]"
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not math.isfinite(v):
        given = "nan" if isinstance(value, float) and math.isnan(value) else shown(value)
        raise InputError(f"value {given} is not {what}; allowed: {what} in {rng}{unit}", file=file, field=field)
    if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
        raise InputError(f"value {v:g}{unit} is out of range; allowed: {what} in {rng}{unit}", file=file, field=field)
    return v
