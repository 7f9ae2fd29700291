"""Compile (or load from numba's on-disk cache) the hot-loop kernels before a process announces
itself, so that its first control step is as fast as the others. On a fresh checkout the first
compilation takes a few seconds; later processes load the cache in well under a second."""

from __future__ import annotations

import numpy as np

from ..afttcs.controller import TrackingController, load_controller_config
from ..params import load_vehicle_config
from ..vehicle.plant import Plant


def warm_up(vcfg=None, ccfg=None, kinds=("afttcs", "mrac")) -> None:
    """A throwaway plant step, three steps of each controller in ``kinds`` and a lossy-link plan,
    with the real argument types."""
    vcfg = vcfg or load_vehicle_config()
    ccfg = ccfg or load_controller_config()
    plant = Plant(vcfg)
    y = plant.measure()
    for kind in kinds:
        ctrl = TrackingController(vcfg.vehicle, ccfg, kind, y)
        # the second step runs the ATSKF, the third bridges a lost state (a prediction first)
        for applied in (None, None, [None, None]):
            u = ctrl.step(y, np.array([0.0, 0.0, 1.0, 0.0]), applied).u
            plant.step(u)
        ctrl.predicted_inputs(u, np.array([0.0, 0.0, 1.0, 0.0]), 2)   # the companion's plan
    Plant(vcfg, kind="rigid_body").step(np.full(4, vcfg.vehicle.hover_input))
