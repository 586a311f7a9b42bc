"""The model code checked on a published vehicle (docs/model.md §10): REMUS 100 as Prestero 2001 published
it, entered in the vehicle format, against an implementation of his equations of motion written from the
thesis apart from the model's force code (taipan_sitl.validation.prestero), and against his sea trial."""
from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import math

import numpy as np
import pytest

from taipan import cli
from taipan_sitl.validation import manoeuvres as mv
from taipan_sitl.validation import prestero
from taipan_sitl.dynamics.forces import FORCE_NAMES, hydro_coefficients
from taipan_sitl.dynamics.model import TaipanModel, quaternion_from_euler
from taipan_sitl.validation.prestero import REMUS, PresteroRemus, added_mass_cross_terms
from taipan_sitl.files.vehicle import OPTIONAL, VehicleError, load_vehicle, parse_vehicle, scale_hydrodynamics


@pytest.fixture(scope="module")
def remus():
    return load_vehicle("remus100")


@pytest.fixture(scope="module")
def table(remus):
    """The validation table, computed once: (rows by (manoeuvre, figure))."""
    return {(r["manoeuvre"], r["figure"]): r for r in mv.validation(remus, reference=True)}


def test_the_reference_is_independent_of_the_model_code():
    tree = ast.parse(inspect.getsource(prestero))
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imported <= {"__future__", "math", "numpy"}
    for module in (prestero, mv):          # model-side: no MAVLink
        source = inspect.getsource(module)
        assert "taipan_link" not in source and "pymavlink" not in source


def test_the_vehicle_file_holds_prestero_s_published_numbers(remus):
    p = remus.params
    assert (p["mass"], p["weight"], p["buoyancy"], p["zg"]) == (30.48, 299.0, 306.0, 0.0196)
    assert (p["Yvv"], p["Nrr"], p["Mqq"], p["Zww"]) == (-1310.0, -94.0, -188.0, -131.0)
    assert p["thrust_coeff"] * 1500.0 ** 2 == pytest.approx(3.86, rel=1e-7)      # Xprop at 1500 rpm
    assert p["torque_coeff"] * 1500.0 ** 2 == pytest.approx(-0.543, rel=1e-7)    # Kprop
    # The combined linear coefficients times u0, as the format holds them.
    for key, coefficient in (("Zw", -28.6), ("Zq", -5.22), ("Mw", 24.0), ("Mq", -2.0), ("Yv", -28.6),
                             ("Yr", 5.22), ("Nv", -24.0), ("Nr", -2.0)):
        assert p[key] / p["u0"] == pytest.approx(coefficient, rel=1e-12)
    assert all(remus.sources[k].strip() for k in p)


def test_prestero_s_added_mass_formulas_give_his_tabled_cross_terms():
    c = added_mass_cross_terms(REMUS)
    # Table B.1/B.2 values; Mrp and Npq are printed 4.86 / -4.86, his formula gives 4.81 (docs §10).
    tabled = {"Xwq": -35.5, "Xqq": -1.93, "Xvr": 35.5, "Xrr": -1.93, "Ywp": 35.5, "Ypq": 1.93, "Zvp": -35.5,
              "Zrp": 1.93, "Mvp": -1.93, "Nwp": -1.93}
    assert {k: c[k] for k in tabled} == tabled
    assert c["Mrp"] == pytest.approx(4.8096) and c["Npq"] == pytest.approx(-4.8096)
    # His combined Muw +24.0 is the sum of its parts to the table's rounding: Munk, body, fins.
    assert -(REMUS["Zwdot"] - REMUS["Xudot"]) - 4.47 - 6.15 == pytest.approx(24.0, abs=0.06)


def test_mass_matrices_are_the_same(remus):
    assert np.array_equal(TaipanModel(remus).mass_matrix, PresteroRemus().mass_matrix)


def random_states(n: int, seed: int):
    """States of forward flight with sideslip, incidence, rotation, attitude, fins and rpm."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        u = rng.uniform(0.3, 2.0)
        v, w = rng.uniform(-0.3, 0.3, 2)
        p, q, r = rng.uniform(-0.6, 0.6, 3)
        phi, theta, psi = rng.uniform(-0.8, 0.8, 3)
        yield [u, v, w, p, q, r], (phi, theta, psi), rng.uniform(-0.35, 0.35, 2), rng.uniform(-1525.0, 1525.0)


def test_generalized_forces_match_prestero_s_equations_at_random_states(remus):
    model, reference = TaipanModel(remus, ideal_fins=True), PresteroRemus()
    worst = np.zeros(6)
    for nu, euler, (ds, dr), rpm in random_states(200, seed=22):
        s = np.zeros(16)
        s[2], s[3:7], s[7:13], s[15] = 7.0, quaternion_from_euler(*euler), nu, rpm
        mine = model.generalized_forces(s, [ds, dr, rpm])
        theirs = reference.forces([*nu, 0.0, 0.0, 7.0, *euler], ds, dr, rpm)
        worst = np.maximum(worst, np.abs(mine - theirs))
    # The residue is the lift calibration's central difference (Yvv h = 1.3e-4 per m/s of v; docs §3).
    assert worst.max() < 1e-4, worst
    # And the forces are not trivially small: the comparison has teeth.
    assert np.abs(reference.forces([1.5, 0.2, 0.2, 0.3, 0.3, 0.3, 0, 0, 0, 0.3, 0.3, 0], 0.2, 0.2,
                                   1500)).min() > 0.3


@pytest.mark.slow
@pytest.mark.parametrize("manoeuvre, tolerance_pct", [
    ("stern planes +10 deg", 0.5), ("stern planes -10 deg", 0.5), ("pitch decay at rest", 0.5),
    ("pitch decay at cruise", 0.5), ("turn 4 deg", 1.0), ("turn 15 deg", 1.0),
    ("straight run 1500 rpm", 0.5)])
def test_manoeuvres_match_prestero_s_equations(table, manoeuvre, tolerance_pct):
    rows = [r for (name, _), r in table.items() if name == manoeuvre]
    assert rows
    for r in rows:
        assert abs(r["prestero_diff_pct"]) < tolerance_pct, r


@pytest.mark.slow   # reads the manoeuvre table (seconds of simulation), made once for the slow tier
def test_manoeuvres_say_what_the_vehicle_does(table):
    """Signs and sizes a reader can check: +delta_s dives nose down, +delta_r turns to port with the
    propeller torque rolling it to port, the pitch oscillates back through level."""
    assert table[("stern planes +10 deg", "pitch_deg_5s")]["model"] < -5.0
    assert table[("stern planes +10 deg", "depth_rate_m_s_5s")]["model"] > 0.1
    assert table[("stern planes -10 deg", "depth_rate_m_s_5s")]["model"] < -0.1
    assert table[("turn 15 deg", "diameter_m")]["model"] < table[("turn 4 deg", "diameter_m")]["model"]
    assert table[("turn 15 deg", "diameter_m")]["model"] == pytest.approx(11.5, rel=0.02)
    assert table[("pitch decay at rest", "pitch_deg_5s")]["model"] < 0.0 < \
        table[("pitch decay at rest", "pitch_deg_1s")]["model"]


@pytest.mark.slow
def test_sea_trial_speed_at_1500_rpm_and_4_deg_turn(table):
    speed = table[("straight run 1500 rpm", "speed_m_s")]
    assert speed["sea_trial"] == 1.54 and abs(speed["sea_trial_diff_pct"]) < 2.0
    turn = table[("turn 4 deg", "yaw_rate_deg_s")]
    assert turn["sea_trial"] == 10.0 and abs(turn["sea_trial_diff_pct"]) < 20.0


@pytest.mark.slow
def test_without_the_lateral_terms_the_15_deg_turn_misses_prestero(remus, table):
    """The mirrored lateral plane (the format before these terms) cannot reproduce his turn: the
    lateral cross-flow he tuned to his trials is what the turn needs."""
    lateral = {k for k in OPTIONAL["crossflow"]} | {"Yv", "Yr", "Nv", "Nr"}
    mirrored = dataclasses.replace(remus, params={k: v for k, v in remus.params.items() if k not in lateral})
    turn = mv.turning_circle(mv.ModelPlant(mirrored), 15.0)
    reference = table[("turn 15 deg", "diameter_m")]["prestero"]
    assert abs(turn["diameter_m"] / reference - 1.0) > 0.05


@pytest.mark.slow
def test_the_propeller_torque_sets_the_roll_in_a_turn(remus, table):
    without = dataclasses.replace(remus, params=dict(remus.params, torque_coeff=0.0))
    roll = mv.turning_circle(mv.ModelPlant(without), 15.0)["roll_deg"]
    with_torque = table[("turn 15 deg", "roll_deg")]["model"]
    assert with_torque < -5.0 and abs(roll) < 0.5 * abs(with_torque)


def test_a_vehicle_without_the_new_terms_mirrors_and_has_no_torque():
    for name in ("taipan2003", "taipan-physical"):
        vehicle = load_vehicle(name)
        model = TaipanModel(vehicle)
        c = dict(zip(FORCE_NAMES, model.constants[1]))
        assert (c["yvv"], c["yrr"], c["nvv"], c["nrr"]) == (c["zww"], -c["zqq"], -c["mww"], c["mqq"])
        assert (c["yd"], c["nd"], c["kq"]) == (-c["zd"], c["md"], 0.0)
        assert c["kup"] == -2.0 * abs(vehicle["Zuu_delta"]) * vehicle["fin_radius"] ** 2
        assert (c["yuv"], c["yur"], c["nuv"], c["nur"]) == (c["zuw"], -c["zuq"], -c["muw"], c["muq"])


def test_an_optional_key_is_checked_like_the_others(remus):
    text = remus.path.read_text()
    bad = text.replace('Yvv = { value = -1310.0', 'Yvv = { value = 1310.0')
    import tomllib
    with pytest.raises(VehicleError, match="crossflow.Yvv"):
        parse_vehicle(tomllib.loads(bad))
    with pytest.raises(VehicleError, match="crossflow.Yxx"):
        parse_vehicle(tomllib.loads(text.replace("Yvv = {", "Yxx = {")))
    # Scaling the hydrodynamics scales the optional ones too, and leaves the propeller alone.
    scaled = scale_hydrodynamics(remus, 1.2)
    assert scaled["Yvv"] == pytest.approx(1.2 * remus["Yvv"]) and scaled["torque_coeff"] == remus["torque_coeff"]
    assert hydro_coefficients(scaled.params, {})["yvv"] == scaled["Yvv"]


@pytest.mark.slow
def test_validate_command_prints_json_for_remus_and_refuses_an_unknown_vehicle(capsys):
    assert cli.main(["validate", "remus100", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["vehicle"] == "remus100" and out["reference"] == "prestero-2001"
    figures = {(r["manoeuvre"], r["figure"]) for r in out["rows"]}
    assert ("turn 4 deg", "yaw_rate_deg_s") in figures and ("stern planes -10 deg", "pitch_deg_20s") in figures
    assert all(math.isfinite(r["model"]) and r["prestero"] is not None for r in out["rows"])
    assert cli.main(["validate", "no-such-vehicle"]) == 2
    assert "no vehicle file" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("surface", [False, True])
def test_the_batch_steps_remus_bit_for_bit_as_the_one_vehicle_path(remus, surface):
    """The compiled batch runs the same equations: the propeller torque and the lateral terms included,
    at the surface too (the torque is in the dry part of the hull's forces)."""
    from taipan_sitl.dynamics.environment import Environment
    model = TaipanModel(remus, environment=Environment(buoyancy_trim=0.01, current_ned=(0.1, 0.2, 0.0),
                                                       surface=surface))
    rng = np.random.default_rng(5)
    states = np.array([model.trim_state(depth=0.05 if surface else 3.0) for _ in range(6)])
    states[:, 7:13] += rng.normal(0.0, 0.2, (6, 6))
    states[:, 3:7] = [quaternion_from_euler(*rng.normal(0.0, 0.2, 3)) for _ in range(6)]
    commands = np.column_stack([rng.normal(0.0, 0.3, 6), rng.normal(0.0, 0.3, 6), rng.uniform(0, 1525, 6)])
    batch, single = states.copy(), [list(s) for s in states]
    for _ in range(50):
        batch = model.rk4_step(batch, commands, 0.01)
        single = [model.rk4_step(np.array(s), c, 0.01) for s, c in zip(single, commands)]
    assert np.array_equal(batch, np.array(single))
    assert np.abs(batch[:, 10]).max() > 1e-3          # it rolled: the torque and the lateral terms ran


@pytest.mark.process
def test_a_remus_run_record_round_trips_with_its_optional_keys(remus, tmp_path):
    from taipan_link.reading.reader import read_metadata
    from taipan_link.recording.recorder import McapRecorder
    from taipan_sitl.run_record import SitlRunRecord
    record = SitlRunRecord(rate_hz=50.0, lockstep=True, paper=False, duration_s=10.0, timeout_s=5.0,
                           initial_depth=0.0, vehicle=remus)
    path = tmp_path / "remus.mcap"
    with McapRecorder(path, record.to_metadata()):
        pass
    back = SitlRunRecord.from_metadata(read_metadata(path))
    assert back.vehicle.params == remus.params and "torque_coeff" in back.vehicle.params
