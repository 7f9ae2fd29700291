"""Model uncertainty a user can name (uncertainty.py): each kind changes the truth plant as its
physical meaning says, in closed form; the linear plant agrees with the nonlinear one at the
nominal trim; the nominal uncertainty changes nothing, bit for bit; bad values name their key."""

from __future__ import annotations

import numpy as np
import pytest

from qafttc_mav.errors import ConfigError
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import load_scenario
from qafttc_mav.statevec import IF, IPHID, ITHD, IZD, VehicleState
from qafttc_mav.uncertainty import Uncertainty
from qafttc_mav.vehicle.dynamics import state_derivative
from qafttc_mav.vehicle.plant import Plant, linear_truth


@pytest.fixture(scope="module")
def vcfg():
    return load_vehicle_config()


def _hover(p, thrust_each: float) -> np.ndarray:
    return VehicleState.hover((0.0, 0.0, 1.0), thrust_each).to_array()


def test_a_heavier_vehicle_sinks_on_the_nominal_hover_thrust_and_hovers_on_its_own(vcfg):
    p = vcfg.vehicle
    truth = Uncertainty(mass_scale=1.3).physical(p)
    u_h = p.hover_input
    sink = state_derivative(0.0, _hover(p, p.hover_thrust_n), np.full(4, u_h), truth)
    assert sink[IZD] == pytest.approx(p.gravity_mps2 * (1 / 1.3 - 1), rel=1e-12)
    hover = state_derivative(0.0, _hover(p, 1.3 * p.hover_thrust_n), np.full(4, 1.3 * u_h), truth)
    assert hover[IZD] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(hover[IF], 0.0, atol=1e-9)          # F = K u: the motors are settled


def test_a_motor_with_a_thrust_scale_settles_at_that_many_times_k_u(vcfg):
    p = vcfg.vehicle
    truth = Uncertainty(thrust_gain_scale=(0.8, 1.0, 1.2, 1.0)).physical(p)
    u = np.full(4, p.hover_input)
    x = _hover(p, p.hover_thrust_n)
    x[12:16] = p.thrust_gain_n * u * np.array([0.8, 1.0, 1.2, 1.0])
    assert np.allclose(state_derivative(0.0, x, u, truth)[IF], 0.0, atol=1e-9)
    x[12:16] = p.thrust_gain_n * u                          # nominal thrust: motors 1, 3 move
    fd = state_derivative(0.0, x, u, truth)[IF]
    w = p.motor_bandwidth_radps
    assert fd == pytest.approx(w * p.thrust_gain_n * u * (np.array([0.8, 1, 1.2, 1]) - 1))


def test_an_offset_centre_of_gravity_pitches_and_rolls_by_its_thrust_moment(vcfg):
    p = vcfg.vehicle
    cx, cy = 0.01, -0.02
    truth = Uncertainty(cog_offset_m=(cx, cy), inertia_scale=1.5).physical(p)
    x = _hover(p, p.hover_thrust_n)
    xd = state_derivative(0.0, x, np.full(4, p.hover_input), truth)
    lift = 4 * p.hover_thrust_n
    assert xd[ITHD] == pytest.approx(cx * lift / (1.5 * p.iyy_kgm2), rel=1e-12)
    assert xd[IPHID] == pytest.approx(-cy * lift / (1.5 * p.ixx_kgm2), rel=1e-12)


@pytest.mark.parametrize("u", [Uncertainty(mass_scale=1.3),
                               Uncertainty(thrust_gain_scale=(0.9, 1.1, 1.0, 0.8)),
                               Uncertainty(cog_offset_m=(0.02, 0.01), inertia_scale=0.7),
                               Uncertainty(mass_scale=0.8, thrust_gain_scale=1.2)])
def test_the_linear_truth_is_the_nonlinear_truth_at_the_nominal_trim(vcfg, u):
    """At the nominal hover trim, the linear plant's constant forcing c is the nonlinear truth's
    derivative (so both leave the trim the same way), and its A and B are the nonlinear truth's
    Jacobian in the thrusts and inputs."""
    p = vcfg.vehicle
    truth = u.physical(p)
    A, B, c = linear_truth(p, truth, 0.0)
    x0, u0 = _hover(p, p.hover_thrust_n), np.full(4, p.hover_input)
    f0 = state_derivative(0.0, x0, u0, truth)
    rows = [IZD, IPHID, ITHD, *range(IF.start, IF.stop)]
    assert np.allclose(c[rows], f0[rows], atol=1e-9)
    h = 1e-4
    for j in range(4):
        dx = x0.copy()
        dx[12 + j] += h
        col = (state_derivative(0.0, dx, u0, truth) - f0) / h
        assert np.allclose(A[rows, 12 + j], col[rows], atol=1e-5), j
        du = u0.copy()
        du[j] += h
        colu = (state_derivative(0.0, x0, du, truth) - f0) / h
        assert np.allclose(B[rows, j], colu[rows], atol=1e-5), j


@pytest.mark.parametrize("kind", ["nonlinear", "linear", "rigid_body"])
def test_the_nominal_uncertainty_changes_nothing_bit_for_bit(vcfg, kind):
    a = Plant(vcfg, delta_a=-0.4, kind=kind, seed=3)
    b = Plant(vcfg, uncertainty=Uncertainty(delta_a=-0.4), kind=kind, seed=3)
    rng = np.random.default_rng(0)
    for _ in range(200):
        u = vcfg.vehicle.hover_input * (1 + 0.2 * rng.standard_normal(4))
        a.step(u)
        b.step(u)
    assert np.array_equal(a.x, b.x)


def test_delta_a_twice_and_values_out_of_range_name_the_key_and_the_file(tmp_path):
    base = ("name: u\ndescription: t\nduration_s: 5\nplant: nonlinear\n"
            "initial_position_m: [0, 0, 1]\nreference: {initial: [0, 0, 1, 0]}\n")
    cases = {"delta_a: -0.4\nuncertainty: {delta_a: -0.2}\n": "delta_a",
             "uncertainty: {mass_scale: 3.0}\n": "uncertainty.mass_scale",
             "uncertainty: {thrust_gain_scale: [1, 1, 1]}\n": "uncertainty.thrust_gain_scale",
             "uncertainty: {thrust_gain_scale: [1, 1, 0.1, 1]}\n": "uncertainty.thrust_gain_scale",
             "uncertainty: {cog_offset_m: [0.2, 0]}\n": "uncertainty.cog_offset_m",
             "uncertainty: {payload: 1}\n": "uncertainty.payload"}
    for i, (text, key) in enumerate(cases.items()):
        path = tmp_path / f"s{i}.yaml"
        path.write_text(base + text)
        with pytest.raises(ConfigError) as e:
            load_scenario(path)
        assert e.value.key == key and str(path) in str(e.value), (text, str(e.value))


def test_a_scenario_block_reaches_the_plant_and_delta_a_keeps_working(tmp_path):
    path = tmp_path / "payload.yaml"
    path.write_text("name: u\ndescription: t\nduration_s: 5\nplant: nonlinear\n"
                    "initial_position_m: [0, 0, 1]\nreference: {initial: [0, 0, 1, 0]}\n"
                    "uncertainty: {mass_scale: 1.3, thrust_gain_scale: 0.9}\n")
    sc = load_scenario(path)
    assert sc.truth == Uncertainty(mass_scale=1.3, thrust_gain_scale=0.9)
    assert sc.truth.thrust_gains == (0.9,) * 4
    assert load_scenario("scenario1").truth == Uncertainty(delta_a=-0.4)


def _campaign_file(tmp_path, axes_extra: str, sampling: str = "grid") -> str:
    path = tmp_path / "unc.yaml"
    path.write_text("name: unc\nscenario: hover\nduration_s: 8.0\ncontrollers: [mrac]\n"
                    f"sampling: {sampling}\n" + ("cases: 6\nseed: 1\n" if sampling == "random"
                                                 else "") +
                    "axes:\n  motor: [1]\n  loe: [0.0]\n  onset_s: [4.0]\n  delta_a: [0.0]\n"
                    "  seed: [0]\n" + axes_extra)
    return str(path)


def test_campaign_axes_of_uncertainty_and_plant_fly_what_they_name(tmp_path):
    from qafttc_mav.campaign.runner import run_campaign
    from qafttc_mav.campaign.spec import load_campaign
    path = _campaign_file(tmp_path, "  mass_scale: [1.0, 1.3]\n  plant: [nonlinear, linear]\n")
    c = load_campaign(path)
    assert len(c.cases) == 4 and len({k.twin_key() for k in c.cases}) == 4
    heavy = c.flight(c.cases[2])
    assert heavy.truth.mass_scale == 1.3 and heavy.plant == "nonlinear" and heavy.faults == ()
    assert c.flight(c.cases[3]).plant == "linear"
    run_campaign(path, tmp_path / "out", workers=1, stream=None)
    import json
    rows = [json.loads(x) for x in (tmp_path / "out" / "rows.jsonl").read_text().splitlines()]
    rows = {(r["mass_scale"], r["plant"]): r for r in rows if "case_id" in r}
    assert set(rows) == {(1.0, "nonlinear"), (1.0, "linear"), (1.3, "nonlinear"), (1.3, "linear")}
    for plant in ("nonlinear", "linear"):
        assert rows[(1.0, plant)]["error"] is None and not rows[(1.0, plant)]["crashed"]
        # the heavier truth, which the controller does not know, shows in its height error
        assert rows[(1.3, plant)]["rms_z_m"] > 2 * rows[(1.0, plant)]["rms_z_m"], plant
        assert rows[(1.0, plant)]["false_detections"] is None    # mrac: no FDD


def test_a_campaign_without_the_new_axes_draws_the_same_cases(tmp_path):
    from qafttc_mav.campaign.spec import load_campaign
    plain = load_campaign(_campaign_file(tmp_path, "", "random")).cases
    assert all(k.variant == () for k in plain)
    more = load_campaign(_campaign_file(tmp_path, "  inertia_scale: [0.8, 1.2]\n",
                                        "random")).cases
    assert [k.__dict__ | {"variant": ()} for k in more] == [k.__dict__ for k in plain]
    assert all(0.8 <= dict(k.variant)["inertia_scale"] <= 1.2 for k in more)


def test_the_uncertainty_campaign_is_the_grid_it_says():
    from qafttc_mav.campaign.spec import load_campaign
    from conftest import REPO
    c = load_campaign(REPO / "configs" / "campaigns" / "uncertainty.yaml")
    assert len(c.cases) == 2 * 4 * 3 * 3 * 3 and all(k.loe == 0.0 for k in c.cases)
    flights = [c.flight(k) for k in c.cases]
    assert all(f.faults == () for f in flights)
    assert {(f.plant, f.truth.delta_a, f.truth.mass_scale, f.truth.thrust_gain_scale)
            for f in flights} == {(p, d, m, g) for p in ("linear", "nonlinear")
                                  for d in (-0.6, -0.4, 0.0, 0.3) for m in (0.8, 1.0, 1.3)
                                  for g in (0.8, 1.0, 1.2)}
