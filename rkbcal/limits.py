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
* ``MIN_TIMEOUT``: the case's ``run.timeout`` and ``--timeout`` (seconds, wall clock).
* ``MAX_VIEWS``: side views of ``rkbcal angle --views`` (one every 0.05 deg at most).
* ``MAX_POPULATION`` / ``MAX_ITERATIONS`` / ``MAX_OPT_SEEDS``: ``rkbcal optimize``.
"""

from __future__ import annotations

from .errors import InputError

MAX_SEED = 100_000
MAX_REPEATS = 1000
MAX_MPI_RANKS = 4096
MIN_TIMEOUT = 1.0  # s
MAX_RETRIES = 10
MAX_CENTER_POINTS = 100
MAX_STEPS = 1000  # points on an ascent path
MAX_BUDGET = 10_000  # DEM runs of `rkbcal calibrate`
MAX_VIEWS = 3600
MIN_POPULATION = 4
MAX_POPULATION = 1000
MAX_ITERATIONS = 100_000
MAX_OPT_SEEDS = 100


def check_int(value, lo: int | None, hi: int | None, *, field: str, file: str | None = None,
              what: str = "an integer") -> int:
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
