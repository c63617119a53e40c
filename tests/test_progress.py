"""`rkbcal run` shows where a run is: read from the files LIGGGHTS writes (run.progress), on a
terminal only."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rkbcal.run import progress

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "run-progress"  # excerpts of a real rkb run's ke.dat and stdout
SMOKE = ROOT / "cases" / "smoke.toml"


def _grow(job: Path, name: str, lines: list[str], tail: str = "") -> None:
    with open(job / name, "a") as f:
        f.write("".join(line + "\n" for line in lines) + tail)


def test_the_watcher_follows_a_run_phase_by_phase(tmp_path):
    ke = (DATA / "ke.dat").read_text().splitlines()
    out = (DATA / "stdout.txt").read_text().splitlines()
    fill_end = next(i for i, s in enumerate(out) if s.startswith("RKBCAL fill_end_time"))
    lift = next(i for i, s in enumerate(out) if s.startswith("RKBCAL lift_start_time"))
    w = progress.RunWatcher(tmp_path)
    assert w.state().text() == "insert"  # nothing written yet
    _grow(tmp_path, "stdout.txt", out[:fill_end])
    _grow(tmp_path, "ke.dat", ke[:5])  # the header and t = 0 .. 0.72 s
    s = w.state()
    assert (s.phase, s.sim_time) == ("insert", pytest.approx(0.720205))
    assert s.ke == pytest.approx(float(ke[4].split()[2]) + float(ke[4].split()[3]))
    _grow(tmp_path, "stdout.txt", out[fill_end:lift])
    assert w.state().phase == "settle"
    _grow(tmp_path, "stdout.txt", out[lift : lift + 1])
    _grow(tmp_path, "ke.dat", ke[5:10], tail="24766 1.97")  # a line still being written
    s = w.state()
    assert (s.phase, s.sim_time) == ("lift", pytest.approx(1.97056))
    assert s.tube_bottom == pytest.approx(0.0114894) and s.bean_top == pytest.approx(0.129826)
    assert s.text().startswith("lift, 1.97 s simulated, KE ") and s.text().endswith("tube 11 mm up, top bean 130 mm")
    _grow(tmp_path, "ke.dat", ke[10:])
    _grow(tmp_path, "stdout.txt", out[lift + 1 :])
    s = w.state()
    assert (s.phase, s.sim_time) == ("done", pytest.approx(4.9414))
    assert s.ke == pytest.approx(7.47398e-12 + 1.83445e-09)


def test_a_torn_or_comment_line_is_not_a_reading():
    assert progress.parse_ke_line("# TimeStep v_tsim c_ke c_erot v_ztop v_zcyl") is None
    assert progress.parse_ke_line("24766 1.97") is None
    assert progress.parse_ke_line("1 2 3 4 5 nan") is None
    assert progress.parse_ke_line("0 0 0 0 -1e+20 0") == (0.0, 0.0, 0.0, 0.0, -1e20, 0.0)


def _on_a_terminal(argv: list[str], seconds: float) -> tuple[int, str]:
    main, child = pty.openpty()
    proc = subprocess.Popen(argv, stdin=child, stdout=child, stderr=child, close_fds=True)
    os.close(child)
    chunks, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        ready, _, _ = select.select([main], [], [], 0.5)
        if ready:
            try:
                data = os.read(main, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    proc.wait(timeout=60)
    os.close(main)
    return proc.returncode, b"".join(chunks).decode("utf-8", "replace")


def test_run_shows_its_phase_on_a_terminal_and_nothing_in_a_pipe(tmp_path):
    # a real smoke run, cut by its wall-clock limit: the status line has time to show the phases
    argv = [
        sys.executable,
        "-m",
        "rkbcal.cli",
        "run",
        str(SMOKE),
        "--workdir",
        str(tmp_path / "tty"),
        "--timeout",
        "12",
    ]
    code, text = _on_a_terminal(argv, 120)
    assert code == 2, text  # a timeout is a failed run: one line, exit 2
    assert "run: preparing" in text or "run: insert" in text, text
    assert " s simulated, KE " in text and "| elapsed 0:" in text, text
    piped = subprocess.run(
        [*argv[:-3], str(tmp_path / "pipe"), "--timeout", "5"], capture_output=True, text=True, timeout=120
    )
    assert "s simulated" not in piped.stderr and "elapsed" not in piped.stderr, piped.stderr
