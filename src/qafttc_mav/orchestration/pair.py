"""A SITL + companion pair kept for many lockstep flights (``campaign --transport mavlink``).

Started once (private free ports), then for every flight the driver resets it on the wire and
flies the scenario exactly as ``qafttc-mav run`` does, with no process start:

1. the SITL is held at the end of the previous flight (or at 0 after start-up);
2. ``COMMAND_LONG MAV_CMD_USER_2`` (param1 seed, param2 delta A, param3..5 start x, y, z in the
   model frame, param6 plant kind, its index in
   scenario.PLANTS: 0 nonlinear / 1 linear / 2 rigid_body) -> COMMAND_ACK ACCEPTED: a new plant
   with that seed at time 0, held at 0, faults cleared, armed and hovering in GUIDED
   (sitl.py ``reset_flight``);
3. the driver's usual lockstep flight: holds (MAV_CMD_USER_1) at each event, set-points and
   faults sent while held; the companion restarts its controller when the state's time goes
   back to 0 (companion.py);
4. the flight ends held at its duration, ready for the next reset.

A flight flown so equals a fresh ``run`` of the same scenario and seed (lockstep determinism).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as M

from ..errors import ProcessFailed
from ..scenario import PLANTS, Scenario
from ..sim.runlog import RunLog
from ..mavlink.ids import DRIVER_COMPID, DRIVER_SYSID
from ..mavlink.link import UdpLink
from ..params import load_vehicle_config
from .driver import Driver
from .recorder import Recorder
from .supervision import FlightPorts, ProcessGroup, qafttc_command

log = logging.getLogger(__name__)


class LockstepPair:
    def __init__(self, controller: str, log_dir: Path | None = None,
                 step_timeout_s: float = 20.0, plant: str = "nonlinear"):
        self.controller = controller
        self.plant = plant              # the companion's --plant (its flights' plants: fly)
        self.vcfg = load_vehicle_config()
        self.p = self.vcfg.vehicle
        self.step_timeout_s = step_timeout_s
        ports = FlightPorts.free()
        self.procs = ProcessGroup()
        sitl = qafttc_command() + ["sitl", "--lockstep", "--hold-start",
                        "--gcs-bind", f"127.0.0.1:{ports.sitl_gcs}",
                        "--gcs-remote", f"127.0.0.1:{ports.driver}",
                        "--offboard-bind", f"127.0.0.1:{ports.sitl_offboard}",
                        "--offboard-remote", f"127.0.0.1:{ports.companion}"]
        comp = qafttc_command() + ["companion", "--controller", controller,
                        "--bind", f"127.0.0.1:{ports.companion}",
                        "--remote", f"127.0.0.1:{ports.sitl_offboard}", "--max-idle", "120",
                        "--loe-interval", "0.02", "--predict", "0", "--plant", plant]
        self.link = UdpLink("driver", ("127.0.0.1", ports.driver), ("127.0.0.1", ports.sitl_gcs),
                            DRIVER_SYSID, DRIVER_COMPID, learn_peers=False)
        try:
            self.procs.start("sitl", sitl, log_dir / f"sitl-{controller}.log" if log_dir else None)
            self.procs.start("companion", comp,
                             log_dir / f"companion-{controller}.log" if log_dir else None)
            drv = self._driver(None, True)
            drv.handshake()
            drv.command(M.MAV_CMD_USER_1, 0.0, timeout=self.step_timeout_s)   # held at 0
        except BaseException:
            self.close()
            raise
        self.flights = 0

    def _driver(self, scenario: Scenario | None, with_faults: bool, rec=None) -> Driver:
        return Driver(self.link, rec or Recorder(1, self.p.dt_s, self.p.pwm_input_max),
                       self.procs, scenario, with_faults, self.p.dt_s, self.step_timeout_s)

    def fly(self, scenario: Scenario, seed: int, with_faults: bool = True) -> RunLog:
        """One lockstep flight of ``scenario`` (its faults only if ``with_faults``)."""
        sc = scenario if with_faults else scenario.without_faults()
        if (scenario.plant == "rigid_body") != (self.plant == "rigid_body"):
            raise ValueError(f"this pair's companion flies --plant {self.plant}, not "
                             f"{scenario.plant}: a pair per kind of dynamics (campaign/flights.py)")
        truth = scenario.truth
        if not dataclasses.replace(truth, delta_a=0.0).nominal:
            raise ValueError("a persistent lockstep pair varies only delta_a from flight to "
                             "flight; fly mass, thrust-gain, inertia or centre-of-gravity "
                             "uncertainty in process or with `run`")
        x, y, z = scenario.initial_position_m
        reset = self._driver(None, True)
        self.link.send(self.link.tx.command_long_encode(
            1, 1, M.MAV_CMD_USER_2, 0, float(seed), float(truth.delta_a), float(x), float(y),
            float(z), float(PLANTS.index(scenario.plant)), 0.0))
        ack = reset.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and
                             m.command == M.MAV_CMD_USER_2, self.step_timeout_s,
                             "COMMAND_ACK of the reset")
        if ack.result != M.MAV_RESULT_ACCEPTED:
            raise ProcessFailed(f"the SITL refused the reset: result {ack.result}")
        self.link.receive_raw()                 # nothing of the last flight is recorded
        n = int(round(sc.duration_s / self.p.dt_s))
        rec = Recorder(n, self.p.dt_s, self.p.pwm_input_max)
        drv = self._driver(sc, with_faults, rec)
        t0 = time.perf_counter()
        drv.fly_lockstep()
        drv.finish()
        run = rec.runlog(sc, self.controller)
        run.flight_wall_s = drv.flight_wall_s
        run.overhead_s = time.perf_counter() - t0 - (drv.flight_wall_s or 0.0)
        self.flights += 1
        return run

    def close(self) -> None:
        try:
            self.link.close()
        finally:
            self.procs.stop()
