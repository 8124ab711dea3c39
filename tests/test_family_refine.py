"""The family's envelope refined before a failure is called (issue 18, "the mission motion is the planned motion;
certify the family"): UAVs 9 and 10 of the held-out set benchmarks/timing.py ``formation_set(24, 9503, planar)``,
planned with ``--safe-distance 3 --start-jitter-s 0.5 --firmware px4 --profile mission`` (their rest points and
leg peaks in ``data/family_pair_9503.json``). On the 0.02 s grid (``FAMILY_STEP_S``) the envelope of their
family, read on the model's flight, rounds the windows outwards enough to bring the pair's bound to 2.955 m -- an
export of that plan failed with "may come within 2.956 m ... no extreme flight sampled comes closer than 3.275
m" -- while on a finer grid it proves 3 m. The export's check (``check_flown``) must refine, not fail; the
plan and the export prove the family with one function (``certify_family``)."""

import json
from pathlib import Path

import numpy as np

from formation4d.missions.encoder import Timing
from formation4d.missions.facts import firmware_params
from formation4d.missions.family import REFINE_STEPS_S, certify_family, family_flights, witness
from formation4d.missions.replay import check_flown
from formation4d.settings import Limits
from formation4d.verify.envelope import FAMILY_STEP_S, envelope_separation, flight_envelope

SAFE_M = 3.0
JITTER_S = 0.5


def _pair():
    data = json.loads((Path(__file__).parent / "data" / "family_pair_9503.json").read_text())
    rest = [(np.array(u["rest_t_s"]), np.array(u["rest_m"])) for u in data["uavs"]]
    peaks = [np.array(u["peaks"]) for u in data["uavs"]]
    lim = Limits(safe_distance_m=SAFE_M, speed_mps=5.0, climb_speed_mps=2.5, accel_mps2=3.0, climb_accel_mps2=2.0)
    fw = firmware_params("px4", lim)
    return rest, peaks, fw, Timing(tuple(data["formation_times_s"]), 0.0, None, None, None)


def test_a_bound_failing_on_the_coarse_grid_is_refined_before_the_export_fails():
    rest, peaks, fw, timing = _pair()
    fam = family_flights(rest, peaks, fw, timing, JITTER_S)
    coarse = envelope_separation(
        fam.nominal, SAFE_M, flight_envelope(fam.nominal, (fam.nominal, fam.earliest, fam.latest), JITTER_S)
    )
    assert not coarse.ok and coarse.worst_m < SAFE_M - 0.04  # the grid's rounding: what the export stopped at
    c = coarse.conflicts[0]
    d, *_ = witness(fam, c.pair, c.t_from_s, c.t_to_s, SAFE_M)
    assert d > SAFE_M + 0.2  # no flight of the family comes near: the coarse bound was inconclusive
    chk = check_flown(rest, peaks, fw, timing, {"safe_distance_m": SAFE_M, "start_jitter_s": JITTER_S})
    assert chk.ok and SAFE_M - 1e-6 <= chk.worst_m <= chk.attained_m  # proven on a finer grid
    assert REFINE_STEPS_S[0] < FAMILY_STEP_S


def test_the_plan_and_the_export_prove_the_family_on_one_envelope():
    rest, peaks, fw, timing = _pair()
    fam = family_flights(rest, peaks, fw, timing, JITTER_S)
    on_model = certify_family(fam.nominal, [fam], SAFE_M)
    by_export = check_flown(rest, peaks, fw, timing, {"safe_distance_m": SAFE_M, "start_jitter_s": JITTER_S})
    assert (on_model.ok, on_model.worst_m, on_model.pair) == (by_export.ok, by_export.worst_m, by_export.pair)
