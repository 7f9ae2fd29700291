"""Steps per second of each plant kind, side by side in one sitting (issue 17, item 1).

Two figures per plant: ``Plant.step`` calls per second (one 20 ms control period, four RK4
substeps, the Python call included: what the per-period paths pay), and RK4 substeps per second
inside the compiled period (one call of 10 000 substeps: the integrator alone). The linear plant
has no compiled period (its second figure is empty). Hover inputs at 50 m (every branch the
same as in flight: no contact, no crash; each run checked); best of ``--repeats``.

    PYTHONPATH=src python benchmarks/plant_steps.py [--periods N] [--repeats R]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from qafttc_mav.params import load_vehicle_config
from qafttc_mav.statevec import VehicleState
from qafttc_mav.vehicle.kernels import control_period
from qafttc_mav.vehicle.plant import PLANT_KINDS, Plant

SUBSTEPS = 10_000


def _plant(cfg, kind):
    p = cfg.vehicle
    return Plant(cfg, kind=kind, initial=VehicleState.hover((0.0, 0.0, 50.0), p.hover_thrust_n))


def periods_per_s(cfg, kind, periods, repeats):
    p = cfg.vehicle
    u = np.full(4, p.hover_input)
    best = 0.0
    for _ in range(repeats):
        plant = _plant(cfg, kind)
        plant.step(u)                                   # compiled / loaded before the clock
        t0 = time.perf_counter()
        for _ in range(periods):
            plant.step(u)
        best = max(best, periods / (time.perf_counter() - t0))
        assert not plant.crashed and not plant.on_ground
    return best


def substeps_per_s(cfg, kind, repeats):
    if kind == "linear":
        return None
    p = cfg.vehicle
    u = np.full(4, p.hover_input)
    best = 0.0
    for _ in range(repeats):
        plant = _plant(cfg, kind)
        args = (u, plant.gamma, p.pwm_input_max, plant.u_applied, plant._kernel_params(),
                plant.horizontal_coupling, plant._h)
        if kind == "nonlinear":
            def run(n):
                return control_period(plant.x, *args, n, False)
        else:
            def run(n):
                return plant.rigid.period(plant.x, *args, n, False)
        run(1)
        t0 = time.perf_counter()
        event, _, on_ground = run(SUBSTEPS)
        best = max(best, SUBSTEPS / (time.perf_counter() - t0))
        assert event == 0 and not on_ground
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    cfg = load_vehicle_config()
    out = {}
    for kind in PLANT_KINDS:
        out[kind] = {"periods_per_s": round(periods_per_s(cfg, kind, a.periods, a.repeats)),
                     "rk4_substeps_per_s": (lambda v: None if v is None else round(v))(
                         substeps_per_s(cfg, kind, a.repeats))}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
