"""The vehicle's parameter table (the PARAM_* protocol is params_service.py): SIM_* for the
plant and the fault injection, COM_* / MIS_* / RTL_* / NAV_* for the navigator and the failsafe,
and what setting one does."""

from __future__ import annotations

import dataclasses

from ..autopilot.failsafe import FAILSAFE_HOLD_S
from .params_service import Param, ParamService

# parameters the navigator reads: name -> NavSettings field
NAV_PARAMS = {"MIS_TAKEOFF_ALT": "takeoff_alt_m", "RTL_RETURN_ALT": "rtl_alt_m",
              "NAV_ACC_RAD": "acceptance_radius_m", "COM_OF_LOSS_T": "offboard_loss_s",
              "COM_DISARM_LAND": "disarm_land_s", "COM_DISARM_PRFLT": "disarm_preflight_s"}
READ_WHERE_USED = ("SIM_FS_TMO", "COM_FAIL_ACT_T")


def vehicle_params(vcfg, nav_settings, delta_a: float, failsafe_timeout_s: float) -> list[Param]:
    """The table at start (safety=True: refused while armed and flying; the fault injection of
    the paper, SIM_MOTn_LOE, and its uncertainty SIM_DELTA_A stay open: they are the
    experiment)."""
    v, n, s = vcfg.vehicle, vcfg.noise, nav_settings
    ps = [Param(f"SIM_MOT{i}_LOE", 0.0, 0.0, 1.0, f"LOE factor gamma of motor {i} (eq. 8)")
          for i in range(1, 5)]
    ps += [
        Param("SIM_MASS_KG", v.mass_kg, 0.5, 5.0, "vehicle mass", True),
        Param("SIM_IXX", v.ixx_kgm2, 0.001, 1.0, "roll inertia kg m^2", True),
        Param("SIM_IYY", v.iyy_kgm2, 0.001, 1.0, "pitch inertia kg m^2", True),
        Param("SIM_IZZ", v.izz_kgm2, 0.001, 1.0, "yaw inertia kg m^2", True),
        Param("SIM_ARM_L", v.arm_length_m, 0.05, 1.0, "arm length L m", True),
        Param("SIM_THR_K", v.thrust_gain_n, 10.0, 1000.0, "thrust gain K N per PWM unit", True),
        Param("SIM_MOT_BW", v.motor_bandwidth_radps, 1.0, 200.0, "motor bandwidth rad/s", True),
        Param("SIM_YAW_KY", v.yaw_moment_coeff_m, 0.0, 0.5, "yaw moment per thrust m", True),
        Param("SIM_DRAG_LIN", v.drag_translational_nspm[0], 0.0, 5.0, "translational drag", True),
        Param("SIM_DELTA_A", delta_a, -0.8, 0.8, "model uncertainty dA = x A"),
        Param("SIM_NOISE_POS", n.position_m, 0.0, 1.0, "position noise sigma m", True),
        Param("SIM_NOISE_VEL", n.velocity_mps, 0.0, 1.0, "velocity noise sigma m/s", True),
        Param("SIM_NOISE_ATT", n.attitude_rad, 0.0, 1.0, "attitude noise sigma rad", True),
        Param("SIM_NOISE_RATE", n.rate_radps, 0.0, 1.0, "rate noise sigma rad/s", True),
        Param("SIM_FS_TMO", failsafe_timeout_s, 0.05, 10.0,
              "offboard link-loss failsafe timeout s (real time)", True),
        Param("COM_FAIL_ACT_T", FAILSAFE_HOLD_S, 0.0, 25.0,
              "failsafe: hold this long (s) before landing", True),
        Param("MIS_TAKEOFF_ALT", s.takeoff_alt_m, s.alt_min_m, s.alt_max_m, "takeoff altitude m"),
        Param("RTL_RETURN_ALT", s.rtl_alt_m, s.alt_min_m, s.alt_max_m, "RTL altitude m"),
        Param("NAV_ACC_RAD", s.acceptance_radius_m, 0.05, 2.0, "waypoint acceptance radius m"),
        Param("COM_OF_LOSS_T", s.offboard_loss_s, 0.1, 10.0, "offboard set-point loss s -> HOLD"),
        Param("COM_DISARM_LAND", s.disarm_land_s, 0.0, 20.0, "disarm after landing s"),
        Param("COM_DISARM_PRFLT", s.disarm_preflight_s, 1.0, 60.0,
              "disarm if no take-off within s"),
    ]
    return ps


class VehicleParameters:
    """The table behind the parameter protocol, and its effects: ``vehicle`` gives the plant
    (``vehicle.plant``), the navigator's settings and the fault onset (``vehicle.set_loe``)."""

    def __init__(self, vehicle, service_args):
        self.vehicle = vehicle
        opts = vehicle.opts
        self.service = ParamService(
            vehicle_params(vehicle.vcfg, vehicle.nav.settings, opts.delta_a,
                           opts.failsafe_timeout_s), self.apply, *service_args)

    def apply(self, name: str, value: float) -> None:
        """An accepted PARAM_SET's effect (a ValueError restores the old value)."""
        v = self.vehicle
        if name.startswith("SIM_MOT") and name.endswith("_LOE"):
            v.set_loe(int(name[7]), value)
            return
        if name in NAV_PARAMS:
            setattr(v.nav.settings, NAV_PARAMS[name], value)
            return
        if name in READ_WHERE_USED:
            return
        self._reconfigure_plant()

    def _reconfigure_plant(self) -> None:
        """The plant's physical parameters, delta A and noise from the table."""
        pv = {k: p.value for k, p in self.service.params.items()}
        plant = self.vehicle.plant
        vehicle = dataclasses.replace(
            plant.cfg.vehicle, mass_kg=pv["SIM_MASS_KG"], ixx_kgm2=pv["SIM_IXX"],
            iyy_kgm2=pv["SIM_IYY"], izz_kgm2=pv["SIM_IZZ"], arm_length_m=pv["SIM_ARM_L"],
            thrust_gain_n=pv["SIM_THR_K"], motor_bandwidth_radps=pv["SIM_MOT_BW"],
            yaw_moment_coeff_m=pv["SIM_YAW_KY"], drag_translational_nspm=(pv["SIM_DRAG_LIN"],) * 3)
        noise = dataclasses.replace(plant.cfg.noise, position_m=pv["SIM_NOISE_POS"],
                                    velocity_mps=pv["SIM_NOISE_VEL"],
                                    attitude_rad=pv["SIM_NOISE_ATT"], rate_radps=pv["SIM_NOISE_RATE"])
        plant.reconfigure(vehicle, pv["SIM_DELTA_A"], noise)

    def new_flight(self, delta_a: float) -> None:
        """A new flight's faults cleared and its delta A."""
        for i in range(1, 5):
            self.service.params[f"SIM_MOT{i}_LOE"].value = 0.0
        self.service.params["SIM_DELTA_A"].value = delta_a

    def reboot(self) -> None:
        """A reboot (``Sitl.reboot`` in vehicle.py): the table is kept, as PX4 keeps its
        parameters across a reboot, and the new plant gets its values; the fault injection
        (SIM_MOTn_LOE) is cleared, as PX4's failure injection does not survive a reboot."""
        for i in range(1, 5):
            self.service.params[f"SIM_MOT{i}_LOE"].value = 0.0
        self._reconfigure_plant()
