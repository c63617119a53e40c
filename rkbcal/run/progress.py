"""Where a running simulation is, read from the files LIGGGHTS writes as it goes.

The deck (``templates/rcm.in.j2``) prints ``RKBCAL`` markers at the end of each phase into the
engine's stdout and appends one line per check interval to ``ke.dat`` (step, simulated time,
translational and rotational kinetic energy, the top bean's and the tube bottom's height). A
watcher reads the new bytes of both files; it never touches the run itself, so it works for any
backend whose job directory it can see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from . import engine

KE_LOG_NAME = "ke.dat"
# phase after each marker: insertion until the fill ends, the settle before the lift, the lift
# (with the final settle: the deck stops when the pile is at rest), then done
PHASES = ("insert", "settle", "lift", "done")
_MARKERS = (("RKBCAL fill_end_time", "settle"), ("RKBCAL lift_start_time", "lift"), ("RKBCAL stop_reason", "done"))


@dataclass(frozen=True)
class RunState:
    phase: str  # one of PHASES
    sim_time: float | None  # s simulated
    ke: float | None  # J, translational + rotational
    bean_top: float | None  # m, the top bean's height
    tube_bottom: float | None  # m, the tube's lower edge

    def text(self) -> str:
        parts = [self.phase]
        if self.sim_time is not None:
            parts.append(f"{self.sim_time:.2f} s simulated")
        if self.ke is not None:
            parts.append(f"KE {self.ke:.2g} J")
        if self.phase == "lift" and self.tube_bottom is not None and self.bean_top is not None:
            parts.append(f"tube {self.tube_bottom * 1e3:.0f} mm up, top bean {self.bean_top * 1e3:.0f} mm")
        return ", ".join(parts)


class RunWatcher:
    """Follows one job directory's ``ke.dat`` and engine stdout by their new bytes."""

    def __init__(self, job_dir: str | Path):
        self.job_dir = Path(job_dir)
        self._offsets = {KE_LOG_NAME: 0, engine.STDOUT_NAME: 0}
        self._rest = {KE_LOG_NAME: b"", engine.STDOUT_NAME: b""}
        self.phase = PHASES[0]
        self._last: tuple[float, ...] | None = None

    def _new_lines(self, name: str) -> list[str]:
        path = self.job_dir / name
        try:
            with open(path, "rb") as f:
                f.seek(self._offsets[name])
                data = f.read()
        except OSError:
            return []
        self._offsets[name] += len(data)
        data = self._rest[name] + data
        *lines, self._rest[name] = data.split(b"\n")  # the last piece may be a line still being written
        return [line.decode("utf-8", "replace") for line in lines]

    def state(self) -> RunState:
        for line in self._new_lines(engine.STDOUT_NAME):
            for marker, phase in _MARKERS:
                if line.startswith(marker) and PHASES.index(phase) > PHASES.index(self.phase):
                    self.phase = phase
        for line in self._new_lines(KE_LOG_NAME):
            row = parse_ke_line(line)
            if row is not None:
                self._last = row
        if self._last is None:
            return RunState(self.phase, None, None, None, None)
        _, t, ke, erot, ztop, zcyl = self._last
        top = ztop if math.isfinite(ztop) and abs(ztop) < 1e3 else None  # -1e20 before the first bean
        return RunState(self.phase, t, ke + erot, top, zcyl)


def parse_ke_line(line: str) -> tuple[float, ...] | None:
    """(step, simulated time s, KE translational J, KE rotational J, top bean z m, tube bottom z m)
    of one ``ke.dat`` data line; None for a comment or a torn line."""
    fields = line.split()
    if len(fields) != 6 or line.lstrip().startswith("#"):
        return None
    try:
        row = tuple(float(x) for x in fields)
    except ValueError:
        return None
    return row if all(math.isfinite(x) for x in row) else None
