"""Strict config loading: every unknown, missing, mistyped or out-of-range key is a ConfigError
naming the file and the dotted key; the command line turns it into one line and exit code 2."""

from __future__ import annotations

import copy

import pytest

from conftest import CONFIGS, scenario_dict, write_yaml
from qafttc_mav import cli
from qafttc_mav.afttcs.controller import load_controller_config
from qafttc_mav.config import load_yaml
from qafttc_mav.errors import ConfigError
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import load_scenario


def _mutate(data: dict, dotted: str, value=None, delete=False):
    """Set (or delete) ``a.b[0].c`` in a nested mapping; returns a mutated deep copy."""
    data = copy.deepcopy(data)
    parts = []
    for part in dotted.split("."):
        if "[" in part:
            name, idx = part[:-1].split("[")
            parts += [name, int(idx)]
        else:
            parts.append(part)
    node = data
    for k in parts[:-1]:
        node = node[k]
    if delete:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return data


def _check(exc_info, path, key):
    msg = str(exc_info.value)
    assert str(path) in msg
    assert f"'{key}'" in msg
    assert exc_info.value.key == key
    assert exc_info.value.path == str(path)


# -- the repository's own configs load -----------------------------------------------------------

def test_repository_configs_load():
    v = load_vehicle_config()
    assert v.vehicle.mass_kg == 1.4 and v.vehicle.physics_substeps == 4
    c = load_controller_config()
    assert len(c.atskf.q_state) == 16
    for name in ("scenario1", "scenario2", "scenario3", "hover"):
        s = load_scenario(name)
        assert s.name == name


# -- vehicle config ----------------------------------------------------------------------------

VEHICLE_CASES = [
    # (dotted key to mutate, new value or "DELETE", key named by the error)
    ("vehicle.mass_kgg", 1.4, "vehicle.mass_kgg"),                  # unknown key
    ("noise.colour", "pink", "noise.colour"),                        # unknown key, other section
    ("vehicle.gravity_mps2", "DELETE", "vehicle.gravity_mps2"),      # missing key
    ("noise", "DELETE", "noise"),                                    # missing section
    ("vehicle.mass_kg", "heavy", "vehicle.mass_kg"),                 # wrong type
    ("vehicle.physics_substeps", 4.5, "vehicle.physics_substeps"),   # int expected
    ("vehicle.drag_translational_nspm", [0.01, 0.01], "vehicle.drag_translational_nspm"),
    ("vehicle.drag_rotational", [0.01, "x", 0.01], "vehicle.drag_rotational[1]"),
    ("vehicle.mass_kg", -1.0, "vehicle.mass_kg"),                    # out of range
    ("vehicle.thrust_rate_min_nps", 5.0, "vehicle.thrust_rate_min_nps"),
    ("vehicle.thrust_max_n", 1.0, "vehicle.thrust_max_n"),           # cannot lift m g
    ("noise.position_m", -0.1, "noise.position_m"),
    ("home.lat_deg", 95.0, "home.lat_deg"),
    ("vehicle.mass_kg", float("nan"), "vehicle.mass_kg"),            # not finite
    ("vehicle.control_rate_hz", 0.001, "vehicle.control_rate_hz"),   # sizes a machine can run
    ("vehicle.control_rate_hz", 1e6, "vehicle.control_rate_hz"),
    ("vehicle.physics_substeps", 1000000, "vehicle.physics_substeps"),
]


@pytest.mark.parametrize("dotted,value,key", VEHICLE_CASES)
def test_vehicle_config_errors(tmp_path, dotted, value, key):
    base = load_yaml(CONFIGS / "qballx4.yaml")
    data = _mutate(base, dotted, delete=True) if value == "DELETE" else _mutate(base, dotted, value)
    path = write_yaml(tmp_path / "vehicle.yaml", data)
    with pytest.raises(ConfigError) as ei:
        load_vehicle_config(path)
    _check(ei, path, key)


# -- controller config -------------------------------------------------------------------------

CONTROLLER_CASES = [
    ("atskf.q_gama", 1e-6, "atskf.q_gama"),                           # unknown key
    ("adaptation.rate_k1", "DELETE", "adaptation.rate_k1"),           # missing key
    ("lqr.r_input", [1.0], "lqr.r_input"),                            # wrong type
    ("atskf.adaptive", "yes", "atskf.adaptive"),                      # bool expected
    ("compensation.gamma_max", 1.5, "compensation.gamma_max"),        # out of range
    ("atskf.q_state", [1e-8] * 15, "atskf.q_state"),                  # wrong length
    ("rbfnn.width", 0.0, "rbfnn.width"),
    ("rbfnn.centers_per_input", 100, "rbfnn.centers_per_input"),      # 100^4 centres
    ("detect_threshold", 0.01, "detect_threshold"),                   # below clear_threshold
    ("integral_hold_s", -1.0, "integral_hold_s"),                     # out of range
]


@pytest.mark.parametrize("dotted,value,key", CONTROLLER_CASES)
def test_controller_config_errors(tmp_path, dotted, value, key):
    base = load_yaml(CONFIGS / "afttcs.yaml")
    data = _mutate(base, dotted, delete=True) if value == "DELETE" else _mutate(base, dotted, value)
    path = write_yaml(tmp_path / "afttcs.yaml", data)
    with pytest.raises(ConfigError) as ei:
        load_controller_config(path)
    _check(ei, path, key)


# -- scenario ----------------------------------------------------------------------------------

SCENARIO_CASES = [
    ("durations", 3.0, "durations"),                                  # unknown key
    ("reference.step", [], "reference.step"),                         # unknown nested key
    ("faults[0].when", 1.0, "faults[0].when"),                        # unknown key in a list item
    ("duration_s", "DELETE", "duration_s"),                           # missing key
    ("faults[0].loe", "DELETE", "faults[0].loe"),                     # missing key in a list item
    ("duration_s", "long", "duration_s"),                             # wrong type
    ("faults[0].motor", 2.0, "faults[0].motor"),                      # int expected
    ("reference.initial", [0, 0, 1], "reference.initial"),            # wrong length
    ("delta_a", -2.0, "delta_a"),                                     # out of range
    ("faults[0].motor", 5, "faults[0].motor"),
    ("faults[0].loe", 1.2, "faults[0].loe"),
    ("faults[0].t_s", 99.0, "faults"),                                # after the end of the run
    ("plant", "quantum", "plant"),
]


@pytest.mark.parametrize("dotted,value,key", SCENARIO_CASES)
def test_scenario_errors(tmp_path, dotted, value, key):
    base = scenario_dict(faults=[{"t_s": 3.0, "motor": 2, "loe": 0.3}])
    data = _mutate(base, dotted, delete=True) if value == "DELETE" else _mutate(base, dotted, value)
    path = write_yaml(tmp_path / "scen.yaml", data)
    with pytest.raises(ConfigError) as ei:
        load_scenario(path)
    _check(ei, path, key)


def test_negative_rotational_drag_names_its_key(tmp_path):
    base = load_yaml(CONFIGS / "qballx4.yaml")
    path = write_yaml(tmp_path / "vehicle.yaml",
                      _mutate(base, "vehicle.drag_rotational", [-0.01, 0.012, 0.012]))
    with pytest.raises(ConfigError) as ei:
        load_vehicle_config(path)
    _check(ei, path, "vehicle.drag_rotational")


def test_negative_integral_weight_names_its_key(tmp_path):
    base = load_yaml(CONFIGS / "afttcs.yaml")
    path = write_yaml(tmp_path / "afttcs.yaml", _mutate(base, "lqr.q_integral", [0.01, 0.01, -3, 1]))
    with pytest.raises(ConfigError) as ei:
        load_controller_config(path)
    _check(ei, path, "lqr.q_integral")


def test_malformed_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nduration_s: [1, 2\nplant: nonlinear\n")
    with pytest.raises(ConfigError) as ei:
        load_scenario(bad)
    assert str(bad) in str(ei.value) and "YAML" in str(ei.value)
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError) as ei:
        load_vehicle_config(missing)
    assert str(missing) in str(ei.value)
    top = tmp_path / "list.yaml"
    top.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_controller_config(top)


def test_bare_scenario_name_resolves_to_configs_dir():
    assert load_scenario("scenario3") == load_scenario(CONFIGS / "scenarios" / "scenario3.yaml")
    with pytest.raises(ConfigError) as ei:
        load_scenario("no_such_scenario")
    assert "no_such_scenario.yaml" in str(ei.value)


# -- command line ------------------------------------------------------------------------------

def _cli_error(capsys, argv):
    rc = cli.main(argv)
    err = capsys.readouterr().err
    return rc, err


def test_cli_reports_config_error_in_one_line(tmp_path, capsys):
    data = scenario_dict()
    data["duration_s"] = "long"
    path = write_yaml(tmp_path / "bad.yaml", data)
    rc, err = _cli_error(capsys, ["simulate", str(path), "--out", str(tmp_path / "out")])
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and "duration_s" in lines[0]
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_cli_reports_bad_vehicle_config(tmp_path, capsys, write_scenario):
    scen = write_scenario(duration_s=1.0)
    base = load_yaml(CONFIGS / "qballx4.yaml")
    vpath = write_yaml(tmp_path / "v.yaml", _mutate(base, "vehicle.massy", 1.0))
    rc, err = _cli_error(capsys, ["simulate", str(scen), "--vehicle-config", str(vpath),
                                  "--out", str(tmp_path / "out")])
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(vpath) in lines[0] and "vehicle.massy" in lines[0]


def test_cli_missing_scenario_file(tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    rc, err = _cli_error(capsys, ["simulate", str(missing)])
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and str(missing) in err


def test_cli_malformed_yaml_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nduration_s: [1, 2\nplant: nonlinear\n")
    rc, err = _cli_error(capsys, ["simulate", str(bad)])
    assert rc == 2
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err


def test_scenarios_and_campaigns_by_name_or_path_from_any_directory(tmp_path, monkeypatch):
    """A bare name is looked up in configs/scenarios or configs/campaigns, a relative path
    also under the repository, whatever the working directory; an unknown name is a
    ConfigError that lists the names there are."""
    from qafttc_mav.campaign.spec import load_campaign, resolve_campaign_path
    from qafttc_mav.scenario import load_scenario, resolve_scenario_path
    monkeypatch.chdir(tmp_path)                          # not the repository
    assert load_scenario("scenario2").name == "scenario2"
    assert load_campaign("smoke").name == "smoke"
    assert load_campaign("configs/campaigns/smoke.yaml").name == "smoke"
    assert resolve_scenario_path("configs/scenarios/hover.yaml").exists()
    with pytest.raises(ConfigError, match=r"no scenario named 'scenario4'.*scenario1, "
                                          r"scenario1_payload, scenario2, scenario3"):
        resolve_scenario_path("scenario4")
    with pytest.raises(ConfigError, match=r"no campaign named 'smok'.*envelope, envelope_rigid_body, smoke"):
        resolve_campaign_path("smok")
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario("nowhere/else.yaml")
