"""Shared fixtures: the repository configs, a noise-free copy of the vehicle config, and a helper
that writes small scenario YAMLs to tmp_path (the paper scenarios are 100 s: too slow for tests)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest
import yaml

from qafttc_mav.afttcs.controller import load_controller_config
from qafttc_mav.orchestration.supervision import PORT_SHARE_ENV
from qafttc_mav.params import load_vehicle_config

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
SRC = REPO / "src" / "qafttc_mav"


def pytest_configure(config):
    """Under pytest-xdist (the README's test command: two workers), worker i of n and every
    process it starts hand out only UDP ports p with p % n == i: two workers never give the
    same free port to two of their processes."""
    worker, count = os.environ.get("PYTEST_XDIST_WORKER"), os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if worker and count:
        os.environ[PORT_SHARE_ENV] = f"{int(worker.removeprefix('gw'))}/{int(count)}"


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile numba's kernels once (a fresh checkout has no cache) before any test starts a
    SITL or companion process, so those load the cache instead of compiling side by side."""
    from qafttc_mav.sim.warmup import warm_up
    warm_up()


@pytest.fixture(scope="session")
def vcfg():
    return load_vehicle_config()


@pytest.fixture(scope="session")
def p(vcfg):
    return vcfg.vehicle


@pytest.fixture(scope="session")
def quiet_cfg(vcfg):
    """The vehicle config with every measurement noise sigma set to zero."""
    zero = dataclasses.replace(vcfg.noise, position_m=0.0, velocity_mps=0.0, attitude_rad=0.0,
                               rate_radps=0.0)
    return dataclasses.replace(vcfg, noise=zero)


@pytest.fixture(scope="session")
def ccfg():
    return load_controller_config()


def scenario_dict(duration_s=8.0, faults=(), steps=(), name="short", plant="nonlinear",
                  delta_a=0.0):
    return {
        "name": name,
        "description": "short test scenario",
        "duration_s": duration_s,
        "plant": plant,
        "delta_a": delta_a,
        "initial_position_m": [0.0, 0.0, 1.0],
        "reference": {"initial": [0.0, 0.0, 1.0, 0.0], "steps": [dict(s) for s in steps]},
        "faults": [dict(f) for f in faults],
    }


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture
def write_scenario(tmp_path):
    def _write(filename="short.yaml", **kw):
        return write_yaml(tmp_path / filename, scenario_dict(**kw))
    return _write
