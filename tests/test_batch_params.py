"""Per-run parameters in the compiled batch step: every row steps bit for bit as its own TaipanModel on the
one-vehicle Python path, for vehicles and environments that all differ; the row's layout; bad input; and
the cache key's coverage of what the compiled code runs."""
from __future__ import annotations

import dataclasses
import math
import types

import numpy as np
import pytest

from taipan_sitl.dynamics import model as mdl
from taipan_sitl.batch.batch_params import N_PARAMS, PARAM_NAMES, BatchStepper, param_vector
from taipan_sitl.dynamics.environment import ZERO, Environment
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import HYDRO_KEYS, load_vehicle

RUNS, STEPS, DT = 50, 100, 0.01


def draw(base, rng, i):
    """A vehicle with every hydrodynamic derivative, zg and the actuators perturbed on its own, and an
    environment with a trim, a current (sheared for some), an external load, the surface for some."""
    p = dict(base.params)
    for key in (*HYDRO_KEYS, "zg", "max_deg", "rate_max_deg_s", "servo_tau", "motor_tau", "thrust_coeff"):
        p[key] *= rng.uniform(0.7, 1.3)
    p["Mwdot"] = p["Zqdot"]                              # the added mass stays symmetric
    vehicle = dataclasses.replace(base, name=f"draw{i}", params=p)
    environment = Environment(
        buoyancy_trim=rng.uniform(-0.02, 0.02),
        current_ned=tuple(rng.normal(0.0, 0.2, 3)) if i % 2 else ZERO,
        current_shear_ned=(rng.normal(0.0, 0.01), rng.normal(0.0, 0.01), 0.0) if i % 3 == 0 else ZERO,
        external_force_body=tuple(rng.normal(0.0, 0.5, 3)) if i % 4 == 1 else ZERO,
        external_moment_body=tuple(rng.normal(0.0, 0.3, 3)) if i % 4 != 3 else ZERO,
        surface=i % 5 == 0)
    return vehicle, environment


@pytest.fixture(scope="module")
def draws():
    rng = np.random.default_rng(13)
    base = load_vehicle()
    runs = [draw(base, rng, i) for i in range(RUNS)]
    states, commands = [], []
    for i, (vehicle, environment) in enumerate(runs):
        m = TaipanModel(vehicle, environment=environment)
        s = m.trim_state(depth=0.05 if environment.surface else 2.0)     # at the surface: its slices run
        s[mdl.NU] += rng.normal(0.0, 0.1, 6)
        s[mdl.QUAT] = mdl.quaternion_from_euler(*rng.normal(0.0, 0.2, 3))
        states.append(s)
        # |delta| ~ 0.4 rad: beyond the fin limit for some, so saturation and the rate limit run.
        commands.append([rng.normal(0.0, 0.4), rng.normal(0.0, 0.4), rng.uniform(-200.0, 1500.0)])
    return runs, np.array(states), np.array(commands)


@pytest.mark.slow
@pytest.mark.bitexact
@pytest.mark.parametrize("ideal", [False, True])
def test_every_row_steps_bit_for_bit_as_its_own_model(draws, ideal):
    runs, states, commands = draws
    params = np.stack([param_vector(v, e) for v, e in runs])
    models = [TaipanModel(v, ideal_fins=ideal, environment=e) for v, e in runs]
    stepper = BatchStepper(ideal_fins=ideal)
    batch, single = states, [s.tolist() for s in states]
    for _ in range(STEPS):
        batch = stepper.step(batch, commands, params, DT)
        single = [m._rk4_single(s, c, DT) for m, s, c in zip(models, single, commands)]
        assert np.array_equal(batch, np.array(single))
    # The runs really differ, and the surface ones start partly out of the water (their slices run).
    assert len({tuple(row) for row in params}) == RUNS
    surfaced = [i for i, (_, e) in enumerate(runs) if e.surface]
    assert len(surfaced) == RUNS // 5
    assert all(models[i].submerged_fraction(states[i]) < 1.0 for i in surfaced)
    # One model's (N, 16) batch is the same stepper with N copies of its row.
    m = models[1]
    rows = np.tile(states[1], (4, 1))
    assert np.array_equal(m.rk4_step(rows, commands[1], DT),
                          stepper.step(rows, np.tile(commands[1], (4, 1)), np.tile(params[1], (4, 1)), DT))


@pytest.mark.bitexact
def test_substeps_on_columns_are_the_steps_one_call_each(draws):
    """step_columns' substeps (a campaign's control period in one call, each block stepped in place) are
    `step` called that many times, the surface runs included."""
    runs, states, commands = draws
    params = np.stack([param_vector(v, e) for v, e in runs])
    stepper = BatchStepper()
    one_by_one = states
    for _ in range(3):
        one_by_one = stepper.step(one_by_one, commands, params, DT)
    columns = stepper.step_columns(states.T.copy(), commands.T.copy(), params, DT, 3)
    assert columns.shape == (mdl.N_STATES, RUNS) and np.array_equal(columns.T, one_by_one)
    with pytest.raises(ValueError, match="substeps must be"):
        stepper.step_columns(states.T, commands.T, params, DT, 0)


def test_the_row_holds_the_derived_numbers_by_name():
    vehicle = load_vehicle()
    p = vehicle.params
    env = Environment(buoyancy_trim=0.01, current_ned=(0.2, 0.0, 0.0), external_moment_body=(0.0, 0.3, 0.0))
    row = dict(zip(PARAM_NAMES, param_vector(vehicle, env)))
    assert len(PARAM_NAMES) == N_PARAMS == len(set(PARAM_NAMES)) == len(param_vector(vehicle))
    assert row["rates.fin_max"] == math.radians(p["max_deg"])
    assert row["rates.inv_servo"] == 1.0 / p["servo_tau"]
    assert row["forces.net_weight"] == p["weight"] - (p["buoyancy"] + 0.01 * p["weight"])
    assert row["forces.load_m"] == 0.3 and row["forces.has_load"] == 1.0 and row["forces.has_shear"] == 0.0
    assert (row["rates.has_current"], row["rates.current_n"], row["rates.surface"]) == (1.0, 0.2, 0.0)
    lon = np.linalg.inv(TaipanModel(vehicle).mass_matrix[np.ix_([0, 2, 4], [0, 2, 4])]).ravel()
    assert [row[f"rates.lon_inv{i}"] for i in range(9)] == lon.tolist()
    assert row["forces.zuw"] == TaipanModel(vehicle).lift["zuw"]       # the calibrated lift


def test_bad_input_is_refused_with_the_reason():
    vehicle = load_vehicle()
    stepper = BatchStepper()
    m = TaipanModel(vehicle)
    states, commands = np.tile(m.trim_state(), (2, 1)), np.tile(m.trim_command(), (2, 1))
    params = np.tile(param_vector(vehicle), (2, 1))
    with pytest.raises(ValueError, match="params must have shape"):
        stepper.step(states, commands, params[:, :-1], DT)
    with pytest.raises(ValueError, match="commands must have shape"):
        stepper.step(states, commands[:1], params, DT)
    with pytest.raises(ValueError, match="states must have shape"):
        stepper.step(states[:, :15], commands, params, DT)
    with pytest.raises(ValueError, match="commands must be finite"):
        stepper.step(states, np.where(np.eye(2, 3) > 0, np.nan, commands), params, DT)
    with pytest.raises(ValueError, match="dt must be"):
        stepper.step(states, commands, params, -DT)
    with pytest.raises(ValueError, match="vehicle must be a Vehicle"):
        param_vector("taipan2003")
    with pytest.raises(ValueError, match="geometry"):
        param_vector(dataclasses.replace(vehicle, geometry={}), Environment(surface=True))


def test_the_cache_key_covers_everything_the_kernel_compiles():
    """The key hashes the files of the compiled functions and the constant globals they read; so every
    global name compiled code reads must be one of those functions, a module, a numba intrinsic, a
    builtin or a constant: nothing else could change the machine code without changing the key."""
    from taipan_sitl.batch import batch_kernel
    compiled = (*batch_kernel.COMPILED, batch_kernel._step_all)
    assert {p.name for p in batch_kernel.compiled_sources()} == {
        "forces.py", "hull.py", "equations.py", "batch_step.py", "batch_kernel.py"}
    for f in compiled:
        for name in set(batch_kernel._code_names(f.__code__)):
            if name not in f.__globals__:
                continue                                 # an attribute, a builtin (abs) or a method name
            value = f.__globals__[name]
            assert (value in compiled if isinstance(value, types.FunctionType)
                    else value in batch_kernel.INTRINSICS     # LLVM IR of their own, their code in the key
                    or isinstance(value, (types.ModuleType, bool, int, float, str, tuple, type(np.empty))))\
                , f"{f.__qualname__} reads {name} = {value!r}, which the cache key does not cover"
