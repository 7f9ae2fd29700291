"""qafttc-mav: active fault-tolerant tracking control of a QBall-X4 quadrotor over MAVLink.

Layout (the controller side never imports :mod:`qafttc_mav.vehicle`):

- :mod:`qafttc_mav.params`   -- physical parameters (frozen dataclasses from YAML), shared data
- :mod:`qafttc_mav.vehicle`  -- the truth model: nonlinear dynamics, motors, faults, plant
- :mod:`qafttc_mav.model`    -- linear models of the paper (eq. 3-4, 7, 9-12, 30-31)
- :mod:`qafttc_mav.afttcs`   -- ATSKF (eq. 12-29), MRAC (30-34, 41-44), RBFNN (37-40, 43),
  fault compensation (50-51), controllers ``afttcs`` and ``mrac``
- :mod:`qafttc_mav.scenario` -- scenario configs (references, faults, uncertainty)
- :mod:`qafttc_mav.sim`      -- in-process closed loop (``qafttc-mav simulate``)
- :mod:`qafttc_mav.analysis` -- metrics (DESIGN section 4), time series, plots
- :mod:`qafttc_mav.mavlink`  -- the only place that speaks MAVLink
"""

__version__ = "0.1.0"
