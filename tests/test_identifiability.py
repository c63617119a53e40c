"""bench/identifiability.py on generated records of known gradients: the plane fit, its CI, the angle between
two responses' gradients and the linearised set areas."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def _module():
    spec = importlib.util.spec_from_file_location("identifiability", ROOT / "bench" / "identifiability.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


ident = _module()
P0 = (0.1338, 0.0308)
# coded gradients per coded unit: the angle's mostly along C, the flow rate's at 60 deg to it
G_ANGLE = np.array([16.0, 2.0])
G_FLOW = np.array([-0.02, -0.03])


def write_point(w: Path, point: tuple[float, float], seeds: int, rng) -> None:
    x = ident.coded(point) - ident.coded(P0)
    for s in range(seeds):
        d = w / "jobs" / f"{hash((point, s)) & 0xFFFFFFFF:016x}"
        d.mkdir(parents=True)
        angle = 22.1 + G_ANGLE @ x + rng.normal(0, 1.0)
        flow = 0.2 + G_FLOW @ x + rng.normal(0, 0.01)
        rec = {
            "status": "ok",
            "experiment": "rcm",
            "cpu_time": 240.0 + s,
            "point": {"static_friction_pp": point[0], "rolling_friction_pp": point[1]},
            "responses": {
                "repose_angle": {"readings": {"whole": angle, "band": angle + 4.0}, "unit": "deg"},
                "mass_flow_rate": {"value": flow, "unit": "kg/s"},
            },
        }
        (d / "result.json").write_text(json.dumps(rec))


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    rng = np.random.default_rng(7)
    base = tmp_path_factory.mktemp("ident")
    points = [P0, (P0[0] + 0.04, P0[1]), (P0[0] - 0.04, P0[1]), (P0[0], P0[1] + 0.03), (P0[0], P0[1] - 0.03)]
    dirs = []
    for i, p in enumerate(points):
        w = base / f"w{i}"
        write_point(w, p, 16, rng)
        dirs.append(str(w))
    return ident.main([*dirs, "--runs", "8"])


def test_the_plane_fit_recovers_the_gradients_within_their_ci(study):
    for name, g in (("repose_angle:whole", G_ANGLE), ("mass_flow_rate", G_FLOW)):
        r = study["responses"][name]
        lo, hi = (np.array(v) for v in r["gradient_ci"])
        assert np.all(lo < g) and np.all(g < hi), (name, lo, g, hi)
        assert r["sd"] == pytest.approx(1.0 if "angle" in name else 0.01, rel=0.25)
        assert r["df"] == 5 * 15


def test_the_angle_between_the_gradients_is_the_generated_one(study):
    truth = math.degrees(math.acos(abs(G_ANGLE @ G_FLOW) / (np.linalg.norm(G_ANGLE) * np.linalg.norm(G_FLOW))))
    r = study["responses"]["mass_flow_rate"]
    lo, hi = r["angle_interval"]
    assert lo < truth < hi and r["angle_to_reference"] == pytest.approx(truth, abs=10.0)
    # the band's own other reading is the same response: not compared with itself
    assert "angle_to_reference" not in study["responses"]["repose_angle:band"]


def test_set_areas_are_the_linearised_formulas():
    # one response, g = (1, 0) in a box of half-width 1: the joint set of (C, D) at 95 % (chi2 on 2 df, 5.991) is
    # the band |x| <= 2.448 s, 2 long and 4.895 s wide
    s = 0.1
    area = ident.set_area([np.array([1.0, 0.0])], [s], np.zeros(2))
    assert area == pytest.approx(2 * 2 * math.sqrt(5.991465) * s, rel=0.01)
    # two orthogonal unit gradients: a disc of radius s sqrt(chi2_2,0.95) = 2.448 s
    area2 = ident.set_area([np.array([1.0, 0.0]), np.array([0.0, 1.0])], [s, s], np.zeros(2))
    assert area2 == pytest.approx(math.pi * (s**2) * 5.991465, rel=0.02)


def test_cost_is_the_median_cpu(study):
    assert study["cpu_s_per_run"] == {"rcm": pytest.approx(247.5)}
