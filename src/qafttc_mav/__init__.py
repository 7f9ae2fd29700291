"""qafttc-mav: active fault-tolerant tracking control of a QBall-X4 quadrotor over MAVLink.

Layout (the controller side never imports :mod:`qafttc_mav.vehicle`):

- :mod:`qafttc_mav.params`   -- physical parameters (frozen dataclasses from YAML), shared data
- :mod:`qafttc_mav.vehicle`  -- the truth model: nonlinear dynamics, motors, faults, plant
- :mod:`qafttc_mav.model`    -- linear models of the paper (eq. 3-4, 7, 9-12, 30-31)
- :mod:`qafttc_mav.afttcs`   -- ATSKF (eq. 12-29), MRAC (30-34, 41-44), RBFNN (37-40, learned by the ATSKF),
  fault compensation (50-51), controllers ``afttcs`` and ``mrac``
- :mod:`qafttc_mav.scenario` -- scenario configs (references, faults, uncertainty)
- :mod:`qafttc_mav.sim`      -- in-process closed loop (``qafttc-mav simulate``)
- :mod:`qafttc_mav.analysis` -- metrics (docs/metrics.md), time series, plots
- :mod:`qafttc_mav.mavlink`  -- the only place that speaks MAVLink
"""

__version__ = "0.1.0"


# every module a compiled kernel is built from: its code, or the buffer layouts and parameter
# vectors it reads as compile-time constants
KERNEL_SOURCES = ("layout.py", "statevec.py", "model/rigid_body.py", "vehicle/kernels.py",
                  "vehicle/rigid_plant.py", "afttcs/state.py", "afttcs/kernels.py",
                  "afttcs/atskf_kernel.py", "afttcs/period.py", "afttcs/loss_detector.py",
                  "sim/loop.py")


def _numba_cache_dir() -> None:
    """Point numba's on-disk cache at a directory named by a hash of every kernel source.

    numba keys a cached function on its own file only, and period.period and
    sim/loop.fly_stretch compile in kernels (and layouts) from other files: an edit of
    kernels.py would leave their cached machine code stale (the old control law inside the new
    one). One directory per
    version of the kernel sources rules that out. A NUMBA_CACHE_DIR set by the user is kept as the
    parent. Set before numba is imported (numba reads it then), or on its config if it was."""
    import hashlib
    import os
    import sys
    from pathlib import Path
    here = Path(__file__).parent
    h = hashlib.sha1()
    for rel in KERNEL_SOURCES:
        h.update((here / rel).read_bytes())
    base = os.environ.get("QAFTTC_NUMBA_CACHE_BASE") or os.environ.get("NUMBA_CACHE_DIR")
    if not base:
        base = str(here / "__pycache__")
    os.environ["QAFTTC_NUMBA_CACHE_BASE"] = base          # children see the same parent
    path = str(Path(base) / f"numba-{h.hexdigest()[:12]}")
    os.environ["NUMBA_CACHE_DIR"] = path
    if "numba.core.config" in sys.modules:
        sys.modules["numba.core.config"].CACHE_DIR = path


_numba_cache_dir()
