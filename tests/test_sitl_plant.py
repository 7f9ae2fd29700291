"""``qafttc-mav sitl --plant KIND`` (cli/sitl.py): the plant of a SITL without a scenario, as a
scenario's ``plant:`` chooses it; and MAV_CMD_USER_2's plant index (sitl/commands.py)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from conftest import scenario_dict, write_yaml
from qafttc_mav import cli
from qafttc_mav.cli.sitl import _scenario_vehicle_options
from qafttc_mav.scenario import PLANTS
from qafttc_mav.sitl.commands import Cmd, CommandService
from qafttc_mav.vehicle.plant import PLANT_KINDS


def test_plant_kinds_are_one_list():
    assert PLANTS == PLANT_KINDS == ("nonlinear", "linear", "rigid_body")


@pytest.mark.parametrize("kind", PLANTS)
def test_plant_option_chooses_the_plant_without_a_scenario(kind):
    args = cli.build_parser().parse_args(["sitl", "--plant", kind])
    assert args.plant == kind
    assert _scenario_vehicle_options(args) == {"plant": kind}


def test_without_the_option_the_plant_is_the_scenarios_or_nonlinear(tmp_path):
    args = cli.build_parser().parse_args(["sitl"])
    assert args.plant is None and _scenario_vehicle_options(args) == {}
    path = write_yaml(tmp_path / "lin.yaml", scenario_dict(plant="linear"))
    args = cli.build_parser().parse_args(["sitl", "--scenario", str(path)])
    assert _scenario_vehicle_options(args)["plant"] == "linear"
    # given both, --plant chooses; the rest is the scenario's
    args = cli.build_parser().parse_args(["sitl", "--scenario", str(path), "--plant",
                                          "rigid_body"])
    opts = _scenario_vehicle_options(args)
    assert opts["plant"] == "rigid_body" and opts["start_in_air"]


def test_an_unknown_plant_is_a_clear_usage_error(capsys):
    with pytest.raises(SystemExit) as ei:
        cli.build_parser().parse_args(["sitl", "--plant", "quantum"])
    assert ei.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["qafttc-mav sitl: error: argument --plant: must be one of nonlinear, linear, "
                   "rigid_body, got 'quantum'"]


def test_the_sitl_flies_the_chosen_plant(vcfg):
    from qafttc_mav.sitl.vehicle import Sitl, SitlOptions
    local = ("127.0.0.1", 0)                    # ephemeral ports: nothing else is disturbed
    sitl = Sitl(vcfg, SitlOptions(plant="rigid_body", gcs_bind=local, offboard_bind=local))
    try:
        assert sitl.plant.kind == "rigid_body" and sitl.plant.rigid is not None
        assert sitl.truth_ned().pos[2] == pytest.approx(0.0)    # landed at home, NED
    finally:
        sitl.gcs.close()
        sitl.off.close()


class _Vehicle:
    def __init__(self):
        self.calls = []

    def reset_flight(self, seed, delta_a, position, plant):
        self.calls.append((seed, delta_a, position, plant))
        return M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("index,result", [(0, "nonlinear"), (1, "linear"), (2, "rigid_body"),
                                          (3, None), (-1, None)])
def test_reset_flight_names_the_plant_by_its_index(index, result):
    service = CommandService.__new__(CommandService)
    service.v = _Vehicle()
    cmd = Cmd(M.MAV_CMD_USER_2, (7.0, -0.4, 0.0, 0.0), 1.0, float(index), float("nan"), None,
              (1, 1))
    got = service._reset_flight(None, cmd)
    if result is None:
        assert got == M.MAV_RESULT_DENIED and service.v.calls == []
    else:
        assert got == M.MAV_RESULT_ACCEPTED
        assert service.v.calls == [(7, -0.4, (0.0, 0.0, 1.0), result)]
