"""A motor loss beyond the yaw-balanced envelope on the rigid-body plant, in process (issue 17's
"Must show"; the README's table in "Losing a motor: yaw-free flight").

Per LOE: each motor alone, the onset in hover at 1.5 m (5 s) or 0.5 s into a 1.1 m move to
(1, 0.5, 1.5) m (10 s), ``--seeds`` noise seeds; a commanded landing (the set-point on the
ground below the hold point) at 30 s, the flight 40 s. Figures: crashes; the hand-over's delay
after the onset; the worst distance from the hold point from 5 s after the onset (at least 15 s)
to 30 s; the mean distance over the 2 s before 30 s (the final error); the lowest height after
the onset; the flights that strike the ground before the landing and their worst strike speed
(qballx4.yaml's crash_speed_mps is 2 m/s); the touch-down speed (the sink rate the period before
the ground holds it); false
detections (metrics.false_detections).

    PYTHONPATH=src python benchmarks/motor_loss.py [--loe 0.6,0.7,...] [--seeds N] [--jobs J]
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from qafttc_mav.afttcs.config import load_controller_config
from qafttc_mav.analysis.metrics import false_detections, reconfigured_at
from qafttc_mav.faults import Fault
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import Reference, ReferenceStep, Scenario
from qafttc_mav.sim.simulate import simulate_run

HOLD = np.array([1.0, 0.5, 1.5])
MOVE_S, LAND_S, END_S = 10.0, 30.0, 40.0
GROUND_M = 1e-3                 # on the ground (a vehicle resting there reads a few micrometres)


def scenario(motor: int, loe: float, in_move: bool) -> Scenario:
    steps = (ReferenceStep(t_s=MOVE_S, x=HOLD[0], y=HOLD[1]),
             ReferenceStep(t_s=LAND_S, z=0.0))
    return Scenario(name="motor_loss_bench", description="", duration_s=END_S, plant="rigid_body",
                    delta_a=0.0, initial_position_m=(0.0, 0.0, 1.5),
                    reference=Reference((0.0, 0.0, 1.5, 0.0), steps),
                    faults=(Fault(MOVE_S + 0.5 if in_move else 5.0, motor, loe),))


def flight(args) -> dict:
    motor, loe, in_move, seed = args
    sc = scenario(motor, loe, in_move)
    onset = sc.faults[0].t_s
    run = simulate_run(sc, load_vehicle_config(), load_controller_config(), "afttcs", seed)
    t, x = run.t, run.x
    out = {"motor": motor, "loe": loe, "in_move": in_move, "seed": seed,
           "crashed": bool(run.crashed), "false_detections": false_detections(run)}
    handed = reconfigured_at(run)
    out["hand_over_s"] = None if handed is None else round(handed - onset, 9)
    if run.crashed:
        return out
    k0, k1 = np.searchsorted(t, max(onset + 5.0, MOVE_S + 5.0)), np.searchsorted(t, LAND_S)
    dist = np.linalg.norm(x[:, [0, 2, 4]] - HOLD, axis=1)
    out["worst_from_hold_m"] = float(dist[k0:k1].max())
    out["final_error_m"] = float(dist[k1 - 100:k1].mean())
    out["lowest_m"] = float(x[np.searchsorted(t, onset):k1, 4].min())
    k = np.searchsorted(t, onset)
    hit = np.flatnonzero((x[k + 1:k1, 4] <= GROUND_M) & (x[k:k1 - 1, 4] > GROUND_M))   # strikes
    out["strike_mps"] = float(-x[k + hit, 5].min()) if len(hit) else None
    down = np.flatnonzero(x[k1:, 4] <= GROUND_M)
    out["touch_down_mps"] = float(-x[k1 + down[0] - 1, 5]) if len(down) else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loe", default="0.6,0.7,0.8,0.9,0.95,1.0")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="write every flight's figures here")
    a = ap.parse_args()
    loes = [float(v) for v in a.loe.split(",")]
    jobs = [(m, loe, mv, s) for loe in loes for mv in (False, True) for m in (1, 2, 3, 4)
            for s in range(a.seeds)]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(flight, jobs, chunksize=4))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f)

    def worst(rs, key, fn=max):
        vals = [r[key] for r in rs if r.get(key) is not None]
        return round(fn(vals), 3) if vals else None
    print("| LOE | crashes | hand-over after onset (s) | worst from the hold point, onset in hover / "
          "in the move (m) | worst final error (m) | lowest height after onset (m) | ground "
          "strikes before the landing (worst, m/s) | worst touch-down (m/s) | false detections |")
    print("|---|---|---|---|---|---|---|---|---|")
    for loe in loes:
        rs = [r for r in rows if r["loe"] == loe]
        ok = [r for r in rs if not r["crashed"]]
        hover = [r for r in ok if not r["in_move"]]
        move = [r for r in ok if r["in_move"]]
        struck = [r for r in ok if r.get("strike_mps") is not None]
        print(f"| {loe} | {len(rs) - len(ok)} of {len(rs)} | {worst(rs, 'hand_over_s', min)}-"
              f"{worst(rs, 'hand_over_s')} | {worst(hover, 'worst_from_hold_m')} / "
              f"{worst(move, 'worst_from_hold_m')} | "
              f"{worst(ok, 'final_error_m')} | {worst(ok, 'lowest_m', min)} | "
              f"{len(struck)} ({worst(struck, 'strike_mps')}) | "
              f"{worst(ok, 'touch_down_mps')} | {sum(r['false_detections'] or 0 for r in rs)} |")

if __name__ == "__main__":
    main()
