"""End to end, lockstep, real processes: a motor loss beyond the yaw-balanced envelope on the
rigid-body plant, injected over the wire; the companion hands over to yaw-free flight and says
so on the GCS link (STATUSTEXT, SYS_STATUS, the FDD_YAW event), and the MAVLink run is
``simulate``'s (docs/design-choices.md, "Losing a motor: yaw given up")."""

from __future__ import annotations

import re

import numpy as np
from pymavlink.dialects.v20 import common as M

from e2e_helpers import pid_str, read_tlog, write_scenario
from qafttc_mav.afttcs.controller import load_controller_config
from qafttc_mav.analysis.metrics import controller_metrics, reconfigured_at
from qafttc_mav.mavlink.link import TlogWriter
from qafttc_mav.orchestration.driver import fly
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import simulate_run


def test_a_motor_loss_over_the_wire_hands_over_and_is_announced(tmp_path):
    path = write_scenario(tmp_path / "loss.yaml", duration_s=9.0, name="loss",
                          plant="rigid_body", initial_position_m=[0.0, 0.0, 1.5],
                          reference={"initial": [0.0, 0.0, 1.5, 0.0],
                                     "steps": [{"t_s": 5.0, "x": 0.5}]},
                          faults=[{"t_s": 1.5, "motor": 3, "loe": 0.75}])
    sc = load_scenario(path)
    tlog = TlogWriter(tmp_path / "telemetry.tlog")
    try:
        run = fly(sc, path, "afttcs", seed=0, tlog=tlog, log_dir=tmp_path)
    finally:
        tlog.close()
    assert not run.crashed
    t = reconfigured_at(run)
    assert t is not None and 1.5 < t <= 1.8                 # rebuilt from FDD_YAW3
    msgs = read_tlog(tmp_path / "telemetry.tlog")
    texts = [(m.severity, pid_str(m.text)) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert (M.MAV_SEVERITY_CRITICAL, next(x for _, x in texts if "yaw given up" in x)) in texts
    said = [x for _, x in texts if "yaw given up" in x]
    m = re.match(r"FDD: motor 3 LOE (0\.\d\d), yaw given up$", said[0])
    assert m and 0.55 <= float(m.group(1)) <= 1.0, said
    yaw_ok = [bool(m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_YAW_POSITION)
              for m in msgs if m.get_type() == "SYS_STATUS"]
    assert yaw_ok[0] and not yaw_ok[-1], yaw_ok          # healthy, then yaw given up
    # the same flight in process, to the float32 of the wire
    ref = simulate_run(sc, load_vehicle_config(), load_controller_config(), "afttcs", seed=0)
    assert reconfigured_at(ref) == t
    n = min(len(ref.t), len(run.t))
    assert np.abs(run.x[:n, [0, 2, 4]] - ref.x[:n, [0, 2, 4]]).max() < 1e-4
    m = controller_metrics(run, None)
    assert m["final_error_m"] < 0.15 and m["reconfigured_at_s"] == t
    assert np.abs(run.x[-50:, 11]).min() > 5.0               # spinning: yaw given up
