"""`rkbcal study`: lift-speed sweep, ANOVA, recommendation and measurement moment.

* Hand-made data for the statistics and the moment logic (no engine).
* A synthetic backend (a :class:`rkbcal.testing.SyntheticBackend` injected through the runner or
  click's obj) whose runs write a LIGGGHTS log and a final dump of a cone at a speed-dependent angle,
  measured by the real job code and estimator; the moment run also writes a KE series and the
  intermediate dumps of synthetic cones its deck asks for: the whole stage without LIGGGHTS.
* ``@pytest.mark.liggghts``: the real study on cases/smoke.toml, 2 speeds x 1 repeat.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from rkbcal import testing
from rkbcal.case import load_case
from rkbcal.cli import main
from rkbcal.errors import InputError
from rkbcal.experiments import rcm
from rkbcal.run import engine, jobs
from rkbcal.run.geometry import layout
from rkbcal.run.runner import Runner
from rkbcal.stages import study as st
from rkbcal.util import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "cases" / "smoke.toml"
PNG = b"\x89PNG\r\n\x1a\n"
R = 2.825e-3
EST = 0.2  # deg: the estimator reads SyntheticBackend's lattice cones 0.04-0.12 deg low


def cli(*args, backend=None):
    return CliRunner().invoke(main, [str(a) for a in args], obj={"backend": backend} if backend else None)


def runs_frame(data: dict[float, list], status: dict | None = None) -> pd.DataFrame:
    rows = []
    for speed, angles in data.items():
        for rep, a in enumerate(angles):
            s = (status or {}).get((speed, rep), "ok")
            rows.append(
                {
                    "speed": speed,
                    "repeat": rep,
                    "seed": rep,
                    "repose_angle": a if s == "ok" else math.nan,
                    "sim_time": 3.0,
                    "time_to_rest": 2.0,
                    "wall_time": 10.0 / speed**0.5,
                    "peak_memory_mb": 50.0,
                    "status": s,
                    "job_id": f"j{speed}{rep}",
                }
            )
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- ANOVA, by hand
def test_anova_hand_computed():
    # group means 2, 3, 6; grand mean 11/3; SSB = 3 (25/9 + 4/9 + 49/9) = 26, SSW = 6
    # F = (26 / 2) / (6 / 6) = 13; for F(2, d2): p = (1 + 2F/d2)^(-d2/2) = (16/3)^-3 = 0.0065918
    runs = runs_frame({0.004: [1, 2, 3], 0.014: [2, 3, 4], 0.054: [5, 6, 7]})
    a = st.one_way_anova(runs, alpha=0.05)
    assert a["F"] == pytest.approx(13.0)
    assert a["p"] == pytest.approx((16 / 3) ** -3, rel=1e-6)
    assert (a["df_between"], a["df_within"], a["k"], a["n"]) == (2, 6, 3, 9)
    assert a["significant"] is True and a["note"] == ""


def test_anova_needs_two_valid_runs_per_speed():
    one = st.one_way_anova(runs_frame({0.004: [20.0], 0.014: [21.0]}))
    assert math.isnan(one["F"]) and math.isnan(one["p"])
    assert "fewer than 2 valid runs" in one["note"] and "at least 2 speeds" in one["note"]
    # a speed with a failed repeat is left out, the rest still tested
    runs = runs_frame({0.004: [1, 2, 3], 0.014: [2, 3, 4], 0.054: [5, 6]}, status={(0.054, 1): "failed"})
    a = st.one_way_anova(runs)
    assert a["k"] == 2 and a["speeds"] == "0.004,0.014" and "0.054 m/s (1)" in a["note"]
    assert a["F"] == pytest.approx(1.5)  # SSB 1.5, SSW 4, df 1 and 4
    flat = st.one_way_anova(runs_frame({0.004: [20.0, 20.0], 0.014: [21.0, 21.0]}))
    assert math.isnan(flat["p"]) and "no spread" in flat["note"]


def test_summary_per_speed():
    runs = runs_frame({0.004: [22.0, 22.4], 0.014: [21.8, 21.6], 0.054: [20.0, 21.0]})
    s = st.summarise_speeds(runs).set_index("speed")
    assert s.loc[0.004, "repose_angle_mean"] == pytest.approx(22.2)
    assert s.loc[0.014, "repose_angle_sd"] == pytest.approx(math.sqrt(0.02))
    assert s.loc[0.054, "delta_vs_slowest"] == pytest.approx(-1.7)
    assert list(st.summarise_speeds(runs).columns) == list(st.SUMMARY_COLUMNS)


# --------------------------------------------------------------------------- recommendation
def test_recommend_fastest_within_tolerance():
    runs = runs_frame({0.004: [22.0, 22.2], 0.014: [21.8, 22.0], 0.034: [21.0, 21.2], 0.054: [21.9, 22.3]})
    rec = st.recommend_speed(st.summarise_speeds(runs), runs, tolerance=0.5)
    assert rec["speed"] == 0.054  # |22.1 - 22.1| = 0, the fastest that matches
    assert "within 0.5 deg" in rec["rule"] and "0.004 m/s" in rec["rule"]
    runs = runs_frame({0.004: [22.0, 22.2], 0.014: [21.8, 22.0], 0.054: [20.0, 20.4]})
    rec = st.recommend_speed(st.summarise_speeds(runs), runs, tolerance=0.5)
    assert rec["speed"] == 0.014 and rec["repose_angle"] == pytest.approx(21.9)
    assert "0.054: -1.90" in rec["detail"]


def test_recommend_skips_speeds_with_failed_runs():
    runs = runs_frame(
        {0.004: [22.0, 22.2], 0.014: [22.0, 22.1], 0.054: [22.1, 22.0]}, status={(0.054, 0): "not_settled"}
    )
    rec = st.recommend_speed(st.summarise_speeds(runs), runs, tolerance=0.5)
    assert rec["speed"] == 0.014 and "not eligible (failed runs): 0.054" in rec["detail"]
    # the slowest failing: the next one is the reference
    runs = runs_frame({0.004: [22.0], 0.014: [22.0]}, status={(0.004, 0): "timeout"})
    rec = st.recommend_speed(st.summarise_speeds(runs), runs)
    assert rec["speed"] == 0.014 and "(0.014 m/s)" in rec["rule"]


def test_recommend_ttest_rule():
    runs = runs_frame({0.004: [22.0, 22.4, 22.2], 0.014: [22.1, 22.5, 21.9], 0.054: [19.0, 19.2, 19.1]})
    rec = st.recommend_speed(st.summarise_speeds(runs), runs, rule="ttest", alpha=0.05)
    assert rec["speed"] == 0.014 and "Welch" in rec["rule"]
    with pytest.raises(InputError, match="allowed: tolerance, ttest"):
        st.recommend_speed(st.summarise_speeds(runs), runs, rule="paper")


# --------------------------------------------------------------------------- moment, by hand
def ke_frame(times, ke, cyl, top, clearance=0.005):
    t = np.asarray(times, float)
    df = pd.DataFrame(
        {
            "step": np.arange(len(t)),
            "time": t,
            "ke_translational": ke,
            "ke_rotational": 0.0,
            "top_z": top,
            "cylinder_z": cyl,
        }
    )
    df["ke_total"] = df["ke_translational"]
    df["gap"] = df["cylinder_z"] - df["top_z"] - clearance
    return df


def test_clear_and_rest_times():
    t = np.round(np.arange(0, 6.01, 0.5), 6)  # 0, 0.5, ..., 6
    ke = np.where(t < 3.0, 1e-4, 1e-8)
    ke[t == 4.0] = 2e-6  # a late jolt: KE stays below the threshold only from 4.5 s
    cyl = np.where(t < 1.0, 0.0, 0.01 * (t - 1.0))
    k = ke_frame(t, ke, cyl, 0.02)
    assert st.clear_time(k) == 3.5  # 0.01 (t - 1) > 0.025 from t > 3.5
    assert st.rest_time(k, 1e-6) == 4.5
    k2 = ke_frame(t, np.full(len(t), 1e-3), cyl, 0.02)
    assert math.isnan(st.rest_time(k2, 1e-6))


def test_settle_moment_hand_made():
    t = np.round(np.arange(0, 12.01, 0.25), 6)
    ke = np.where(t < 5.0, 1e-4, 1e-8)
    cyl = np.where(t < 1.0, 0.0, 0.01 * (t - 1.0))
    k = ke_frame(t, ke, cyl, 0.02)  # clear after 3.5 s, KE below from 5.0 s
    times = [3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0]
    angles = [math.nan, 26.0, 24.0, 23.0, 22.4, 22.1, 22.3, 22.0, 22.2, 22.1]
    series = pd.DataFrame({"time": times, "repose_angle": angles})
    m = st.settle_moment(series, k, threshold=1e-6, tolerance=0.5)
    assert (m["t_clear"], m["t_ke"], m["t_rest"]) == (3.5, 5.0, 5.0)
    assert m["t_rpa"] == 7.0  # 23.0 at 6 s is 0.9 off the final 22.1; from 7 s all within 0.5
    assert m["t_star"] == 7.0 and m["rpa_at_t_star"] == 22.4 and m["rpa_final"] == 22.1
    assert m["note"] == ""
    # tighter tolerance: 22.4 and 22.3 are out, from 10 s all within 0.15 of 22.1
    assert st.settle_moment(series, k, 1e-6, tolerance=0.15)["t_star"] == 10.0
    # the KE, not the angle, decides: angle stable from 4 s, KE only from 5 s -> first dump at/after 5 s
    flat = pd.DataFrame({"time": times, "repose_angle": [math.nan] + [22.0] * 9})
    m = st.settle_moment(flat, k, 1e-6, 0.5)
    assert (m["t_rpa"], m["t_star"]) == (4.0, 5.0)
    # a NaN angle after the tube cleared breaks stability
    holes = pd.DataFrame({"time": times, "repose_angle": [math.nan] + [22.0] * 5 + [math.nan] + [22.0] * 3})
    assert st.settle_moment(holes, k, 1e-6, 0.5)["t_star"] == 10.0


def test_settle_moment_undefined_says_why():
    t = np.round(np.arange(0, 5.01, 0.5), 6)
    k = ke_frame(t, np.full(len(t), 1e-4), np.where(t < 1, 0, 0.01 * (t - 1)), 0.02)
    series = pd.DataFrame({"time": [4.0, 5.0], "repose_angle": [22.0, 22.0]})
    m = st.settle_moment(series, k, 1e-6, 0.5)
    assert math.isnan(m["t_star"]) and "not below 1e-06 J" in m["note"] and "raise --fixed-moment" in m["note"]
    k = ke_frame(t, np.full(len(t), 1e-8), np.zeros(len(t)), 0.02)
    m = st.settle_moment(series, k, 1e-6, 0.5)
    assert math.isnan(m["t_star"]) and "not cleared" in m["note"]


def test_read_ke(tmp_path):
    p = tmp_path / "ke.dat"
    p.write_text(
        "# Time-averaged data for fix kelog\n# TimeStep v_tsim c_ke c_erot v_ztop v_zcyl\n"
        "0 0 0 0 -1e+20 0\n100 0.5 2e-6 1e-6 0.05 0.0\n200 1.0 1e-9 1e-9 0.02 0.03\n"
    )
    k = st.read_ke(p, clearance=0.005)
    assert list(k.columns) == list(st.KE_COLUMNS) and len(k) == 3
    assert k["ke_total"].tolist() == pytest.approx([0.0, 3e-6, 2e-9])
    assert math.isnan(k["top_z"].iloc[0])
    assert k["gap"].iloc[2] == pytest.approx(0.005)
    with pytest.raises(InputError, match="no KE series"):
        st.read_ke(tmp_path / "missing.dat")


# --------------------------------------------------------------------------- cases
def test_speed_case_extends_max_time():
    case = load_case(SMOKE)
    assert st.speed_case(case, case.process.lift_speed) is case
    fast = st.speed_case(case, 0.054)
    assert fast.process.lift_speed == 0.054 and fast.process.max_time == case.process.max_time
    slow = st.speed_case(case, 0.004)
    travel = layout(case).lift_travel
    expected = math.ceil((case.process.max_time + travel * (1 / 0.004 - 1 / case.process.lift_speed)) * 10) / 10
    assert slow.process.max_time == expected and slow.process.max_time > case.process.max_time


def test_moment_case_and_sweep_base():
    case = load_case(SMOKE)
    m = st.moment_case(case, 0.5, 5.0)
    assert m.numerics.dump_interval == 0.5 and m.process.measurement_moment == 5.0
    assert m.process.max_time == pytest.approx(5.0 + 2 * case.process.check_interval)
    base, notes = st.sweep_base(m)
    assert base.process.measurement_moment is None and "ignored" in notes[0]
    assert st.sweep_base(case) == (case, [])
    with pytest.raises(InputError, match="below the fixed moment"):
        st.moment_case(case, 5.0, 5.0)
    with pytest.raises(InputError, match="--fixed-moment"):
        st.moment_case(case, 0.5, 0.0)


def test_parse_speeds():
    assert st.parse_speeds(None) == list(st.DEFAULT_SPEEDS)
    assert st.parse_speeds("0.054, 0.004,0.014,0.004") == [0.004, 0.014, 0.054]
    with pytest.raises(InputError, match="--speeds: value 'fast' is not a number"):
        st.parse_speeds("0.004,fast")
    with pytest.raises(InputError, match="out of range"):
        st.parse_speeds("0,0.01")


# --------------------------------------------------------------------------- synthetic engine
def cone(angle: float, base: float = 0.08) -> pd.DataFrame:
    """A settled cone of spheres on z = 0: columns on a square grid up to the surface."""
    tan = math.tan(math.radians(angle))
    height = base * tan
    step = 2 * R
    g = np.arange(-base, base + step, step)
    rows = []
    for x in g:
        for y in g:
            top = height - tan * math.hypot(x, y)
            if top < 2 * R:
                continue
            zs = list(np.arange(R, top - R, 2 * R)) + [top - R]
            rows += [(x, y, z) for z in zs]
    a = np.array(rows)
    return pd.DataFrame({"x": a[:, 0], "y": a[:, 1], "z": a[:, 2], "radius": R})


def dump_text(atoms: pd.DataFrame, step: int) -> str:
    head = [
        "ITEM: TIMESTEP",
        str(step),
        "ITEM: NUMBER OF ATOMS",
        str(len(atoms)),
        "ITEM: BOX BOUNDS ff ff ff",
        "-0.2 0.2",
        "-0.2 0.2",
        "-0.01 0.3",
        "ITEM: ATOMS id type mol x y z vx vy vz radius",
    ]
    body = [f"{i + 1} 1 0 {r.x:.6g} {r.y:.6g} {r.z:.6g} 0 0 0 {r.radius:.6g}" for i, r in enumerate(atoms.itertuples())]
    return "\n".join(head + body) + "\n"


def fake_ke(t):
    """The KE series of the fake moment run: lift at 0.7 s; KE below 1e-6 J from 2.81 s."""
    ke = np.where(t < 0.7, 1e-3, 1e-4)
    decay = t >= 2.605
    ke[decay] = 1e-4 * 10 ** (-(t[decay] - 2.605) / 0.1)
    return ke


FAKE_ANGLES = [(1.0, 40.0), (2.0, 38.0), (3.0, 32.0), (4.0, 30.0)]  # from time -> angle of the dumped cone


LIFT_START = 0.7  # s: the fake runs' lift start (RKBCAL lift_start_time)


def adaptive_stop(speed: float) -> float:
    """The fake adaptive runs' stop (RKBCAL sim_time): the lift, 0.03 m of travel, 0.2 s to rest."""
    return LIFT_START + 0.03 / speed + 0.2


class FakeEngine(testing.SyntheticBackend):
    """A backend without LIGGGHTS: a run's pile angle depends on its lift speed (params.json's lift_speed);
    the moment run (params.json's measurement_moment set) also gets the ke.dat and the intermediate dumps
    its deck asks for (``dump ... custom N post/dump.*.txt``), and its final dump comes just after them."""

    @staticmethod
    def angle(speed, seed):
        return 30.0 - 40.0 * speed + 0.2 * math.sin(7.0 * seed + 100 * speed)

    def respond(self, point, seed, params):
        v = params["lift_speed"]
        angle = self.angle(v, seed) if params["measurement_moment"] is None else 30.0
        return testing.Outcome("ok", angle, wall_time=1.0 / v, cpu_time=1.0 / v)

    def run(self, job_dir, deck, **kw):
        er = super().run(job_dir, deck, **kw)  # log.liggghts and post/final.dump of a cone at respond()'s angle
        d = Path(job_dir)
        params = json.loads((d / jobs.PARAMS_NAME).read_text())
        v, fixed = params["lift_speed"], params["measurement_moment"]
        sim_time = adaptive_stop(v)
        if fixed is not None:
            dt = params["timestep"]
            t = np.round(np.arange(0.0, fixed + 1e-9, 0.01), 6)
            steps = np.round(t / dt).astype(int)
            cyl = np.where(t < LIFT_START, 0.0, v * (t - LIFT_START))
            top = np.where(t < 2.0, 0.03, 0.02)
            lines = ["# fake", "# TimeStep v_tsim c_ke c_erot v_ztop v_zcyl"]
            lines += [f"{s} {a:.6g} {k:.6g} 0 {z:.6g} {c:.6g}" for s, a, k, z, c in zip(steps, t, fake_ke(t), top, cyl)]
            atomic_write_text(d / "ke.dat", "\n".join(lines) + "\n")
            every = int(re.search(r"^dump\s+\S+\s+all\s+custom\s+(\d+)\s+post/dump", (d / deck).read_text(), re.M)[1])
            # a dump every `every` steps up to the fixed moment (the nearest multiple: the deck's steps round)
            dump_steps = [k * every for k in range(int(round(fixed / (every * dt))) + 1)]
            for step in dump_steps:
                tk = step * dt
                ang = next((a for t0, a in reversed(FAKE_ANGLES) if tk >= t0 - 1e-9), 45.0)
                atoms = cone(ang) if tk >= 1.0 - 1e-9 else cone(45.0).head(50)
                (d / "post" / f"dump.{step}.txt").write_text(dump_text(atoms, step))
            final = (d / rcm.FINAL_DUMP).read_text().split("\n")
            assert final[0] == "ITEM: TIMESTEP"
            final[1] = str(max(dump_steps[-1], int(steps[-1])) + 7)  # after the intermediate dumps
            (d / rcm.FINAL_DUMP).write_text("\n".join(final))
            sim_time = float(t[-1])
        log = d / engine.LOG_NAME
        text = re.sub(r"^RKBCAL sim_time \S+$", f"RKBCAL sim_time {sim_time!r}", log.read_text(), flags=re.M)
        text = re.sub(r"^RKBCAL lift_start_time \S+$", f"RKBCAL lift_start_time {LIFT_START!r}", text, flags=re.M)
        log.write_text(text)
        return er


@pytest.fixture
def fake_engine():
    return FakeEngine()


def smoke_at_paper_speed(tmp_path: Path) -> Path:
    """cases/smoke.toml lifted at the paper's 0.014 m/s (the file lifts faster, for CI), the case speed
    these tests sweep around."""
    text = re.sub(r"(?m)^lift_speed = [0-9.]+", "lift_speed = 0.014", SMOKE.read_text(), count=1)
    out = tmp_path / "smoke014.toml"
    out.write_text(text)
    return out


def test_fake_study_end_to_end(fake_engine, tmp_path):
    w = tmp_path / "w"
    case = smoke_at_paper_speed(tmp_path)
    out = st.study(
        w,
        case,
        runner=Runner(w, backend=fake_engine, jobs=2),
        speeds="0.004,0.014,0.054",
        repeats=2,
        dump_interval=1.0,
        fixed_moment=5.0,
    )
    assert fake_engine.started == 3 * 2 + 1  # 0.014 is the case's speed: its seed 0 is the adaptive reference
    folder = w / "study"
    for name in (
        "lift_speed.csv",
        "lift_speed_summary.csv",
        "lift_speed_anova.csv",
        "lift_speed.png",
        "moment.csv",
        "moment_ke.csv",
        "moment.png",
        "recommendation.csv",
    ):
        assert (folder / name).is_file(), name
    assert (folder / "lift_speed.png").read_bytes()[:8] == PNG and (folder / "moment.png").read_bytes()[:8] == PNG
    runs = pd.read_csv(folder / "lift_speed.csv")
    assert list(runs.columns) == list(st.RUN_COLUMNS) and len(runs) == 6
    for r in runs.itertuples():  # the CSV is what the job directories say
        res = jobs.load_result(jobs.job_dir(w, r.job_id))
        assert res["repose_angle"] == pytest.approx(r.repose_angle) and res["seed"] == r.seed
        assert r.repose_angle == pytest.approx(FakeEngine.angle(r.speed, r.seed), abs=EST)
    assert runs.loc[runs["speed"] == 0.004, "max_time"].iloc[0] > runs.loc[runs["speed"] == 0.014, "max_time"].iloc[0]
    summary = pd.read_csv(folder / "lift_speed_summary.csv")
    assert summary["n_valid"].tolist() == [2, 2, 2]
    assert summary["anova_p"].nunique() == 1 and 0 <= summary["anova_p"].iloc[0] <= 1
    expected = st.one_way_anova(runs)
    assert out.anova["F"] == pytest.approx(expected["F"])

    m = out.moment
    # clear: 0.014 (t - 0.7) > 0.02 + 0.005 from t > 2.4857 s; KE < 1e-6 J from 2.81 s
    assert m["t_clear"] == pytest.approx(2.49, abs=1e-6) and m["t_ke"] == pytest.approx(2.81, abs=1e-6)
    series = pd.read_csv(folder / "moment.csv")
    assert series["cleared"].tolist() == [False, False, False, True, True, True, True]
    assert series["repose_angle"].isna().tolist() == [True, True, True, False, False, False, False]
    assert series["repose_angle_raw"].iloc[1] == pytest.approx(40.0, abs=1.0)  # tube not clear: indicative only
    assert series["repose_angle"].iloc[3] == pytest.approx(32.0, abs=1.0)
    assert series["repose_angle"].iloc[4:].tolist() == pytest.approx([30.0] * 3, abs=0.5)
    assert m["t_rpa"] == pytest.approx(4.0, abs=1e-3) and m["t_star"] == pytest.approx(4.0, abs=1e-3)
    assert m["adaptive_stop"] == pytest.approx(adaptive_stop(0.014))
    rec = pd.read_csv(folder / "recommendation.csv").set_index("item")
    assert list(rec.index) == ["lift_speed", "measurement_moment", "fixed_moment", "adaptive_stop"]
    assert rec.loc["measurement_moment", "value"] == pytest.approx(4.0, abs=1e-3)
    assert rec.loc["fixed_moment", "value"] == 5.0
    # angle(v) = 30 - 40 v (+-0.2): 0.014 is 0.4 below 0.004, 0.054 is 2 below -> 0.014
    assert rec.loc["lift_speed", "value"] == 0.014 and "within 0.5 deg" in rec.loc["lift_speed", "rule"]

    # resume: nothing reruns, same answers
    again = st.study(
        w,
        case,
        runner=Runner(w, backend=fake_engine, jobs=2),
        speeds="0.004,0.014,0.054",
        repeats=2,
        dump_interval=1.0,
        fixed_moment=5.0,
    )
    assert fake_engine.started == 7
    assert again.moment["t_star"] == m["t_star"]


def test_fake_study_reference_run_when_case_speed_not_swept(fake_engine, tmp_path):
    w = tmp_path / "w"
    out = st.study(
        w,
        smoke_at_paper_speed(tmp_path),
        runner=Runner(w, backend=fake_engine, jobs=2),
        speeds="0.034,0.054",
        repeats=1,
        dump_interval=1.0,
        fixed_moment=5.0,
    )
    assert fake_engine.started == 2 + 1 + 1  # sweep, adaptive reference at 0.014, moment run
    assert math.isnan(out.anova["p"]) and any("ANOVA" in n for n in out.notes)
    assert len(out.runs) == 2 and out.moment["speed"] == 0.014


def test_study_refuses_a_different_case_in_the_workdir(fake_engine, tmp_path):
    w = tmp_path / "w"
    w.mkdir()
    (w / "case.toml").write_text((ROOT / "cases" / "rkb.toml").read_text())
    with pytest.raises(InputError, match="different case.toml"):
        st.study(
            w,
            SMOKE,
            runner=Runner(w, backend=fake_engine),
            speeds="0.014",
            repeats=1,
            dump_interval=1.0,
            fixed_moment=5.0,
        )
    assert fake_engine.started == 0


def test_cli_study_fake(fake_engine, tmp_path):
    res = cli(
        "study",
        SMOKE,
        "--workdir",
        tmp_path / "w",
        "--speeds",
        "0.014,0.054",
        "--repeats",
        "2",
        "--moment-dump-interval",
        "1",
        "--fixed-moment",
        "5",
        "--quiet",
        backend=fake_engine,
    )
    assert res.exit_code == 0, res.output + res.stderr
    assert "one-way ANOVA: F" in res.output and "t* 4 s" in res.output
    assert "recommended lift_speed" in res.output and "--set process.measurement_moment=4" in res.output


def test_cli_study_json(fake_engine, tmp_path):
    import json

    w = tmp_path / "w"
    args = ["--speeds", "0.014,0.054", "--repeats", "2", "--moment-dump-interval", "1", "--fixed-moment", "5"]
    res = cli("study", SMOKE, "--workdir", w, *args, "--quiet", "--json", backend=fake_engine)
    assert res.exit_code == 0, res.output + res.stderr
    data = json.loads(res.stdout)  # the result alone on stdout
    assert data["stage"] == "study" and data["speeds"] == [0.014, 0.054] and data["n_valid"] == 4
    assert [r["speed"] for r in data["summary"]] == [0.014, 0.054]
    assert data["moment"]["t_star"] == pytest.approx(4, abs=1e-3)
    assert {"lift_speed", "measurement_moment"} <= {r["item"] for r in data["recommendation"]}
    assert data["files"]["recommendation"] == str(w / "study" / "recommendation.csv")


@pytest.mark.parametrize(
    "args,words",
    [
        (["--speeds", "0.004,abc"], "--speeds: value 'abc' is not a number"),
        (["--moment-dump-interval", "6", "--fixed-moment", "5"], "below the fixed moment"),
    ],
)
def test_cli_study_bad_input_exit_2(fake_engine, tmp_path, args, words):
    res = cli("study", SMOKE, "--workdir", tmp_path / "w", *args, backend=fake_engine)
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rkbcal: error: ") and words in lines[0], res.stderr


# --------------------------------------------------------------------------- real engine
@pytest.mark.liggghts
def test_real_smoke_study(tmp_path):
    w = tmp_path / "w"
    out = st.study(
        w, SMOKE, runner=Runner(w, jobs=2), speeds="0.014,0.054", repeats=1, dump_interval=0.5, fixed_moment=5.0
    )
    assert out.runs["status"].tolist() == ["ok", "ok"], out.runs["message"].tolist()
    assert out.runs["repose_angle"].between(5, 60).all()
    # faster lift, less simulated time to rest
    t = out.summary.set_index("speed")["time_to_rest_mean"]
    assert t[0.054] < t[0.014]
    assert math.isnan(out.anova["p"])  # 1 repeat: not computed, and said so
    m = out.moment
    assert out.moment["moment_status"] == "ok"
    assert m["t_clear"] < 5.0 and m["t_ke"] < 5.0
    assert m["t_star"] >= max(m["t_clear"], m["t_ke"]) and m["t_star"] <= 5.1
    # dumps and the stop rule do not change the trajectory: the adaptive run's stop sits before t* + one
    # dump interval and its angle matches the settled angle of the long run
    assert m["adaptive_stop"] <= m["t_star"] + 0.5
    assert m["rpa_at_adaptive_stop"] == pytest.approx(m["rpa_final"], abs=0.5)
    assert abs(m["rpa_at_t_star"] - m["rpa_final"]) <= 0.5
    series = pd.read_csv(w / "study" / "moment.csv")
    assert series["cleared"].any() and series.loc[series["cleared"], "repose_angle"].notna().all()
    rec = pd.read_csv(w / "study" / "recommendation.csv")
    assert rec["item"].tolist() == ["lift_speed", "measurement_moment", "fixed_moment", "adaptive_stop"]
    assert rec["rule"].str.len().min() > 0
    assert rec.loc[0, "value"] in (0.014, 0.054)
