"""The numerical linearisation of the nonlinear model returns the paper's structure and numbers."""
import numpy as np
import pytest

from taipan_sitl.dynamics.linearize import (depth_plane_model, lateral_model, longitudinal_model, pitch_model,
                                            yaw_model)
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import load_vehicle, parse_vehicle

# docs/model.md §6, printed to 4-5 significant digits.
PRINTED_A = np.array([[-1.9191, -0.2941, 0.0155, 0.0],
                     [-3.6168, -2.6839, -0.8354, 0.0],
                     [0.0, 1.0, 0.0, 0.0],
                     [1.0, 0.0, -1.0, 0.0]])
PRINTED_B = np.array([-0.2204, -0.8680, 0.0, 0.0])
# Central differences with h = 1e-7 on forces of O(100 N per m/s): agreement to ~1e-6 relative.
NUMERIC = dict(rtol=2e-6, atol=2e-7)


def paper_structure(p):
    """The paper's (2.5) built by hand from the vehicle's derivatives: what the numbers must be."""
    m, u0 = p["mass"], p["u0"]
    mass = np.array([[m - p["Zwdot"], -p["Zqdot"]], [-p["Mwdot"], p["Iy"] - p["Mqdot"]]])
    forces = np.array([[p["Zw"], p["Zq"] + m * u0, 0.0, 0.0],
                       [p["Mw"], p["Mq"], -p["weight"] * p["zg"], 0.0]])
    A = np.zeros((4, 4))
    A[:2] = np.linalg.solve(mass, forces)
    A[2, 1], A[3, 0], A[3, 2] = 1.0, 1.0, -u0
    B = np.zeros(4)
    B[:2] = np.linalg.solve(mass, [p["Zuu_delta"] * u0 ** 2, p["Muu_delta"] * u0 ** 2])
    return A, B


@pytest.mark.parametrize("name", ["taipan2003", "taipan-physical"])
def test_depth_plane_model_has_the_paper_structure(name):
    model = TaipanModel(name)
    A, B = depth_plane_model(model)
    A_ref, B_ref = paper_structure(model.vehicle.params)
    np.testing.assert_allclose(A, A_ref, **NUMERIC)
    np.testing.assert_allclose(B, B_ref, **NUMERIC)


def test_taipan2003_reproduces_design_section_3():
    A, B = depth_plane_model(TaipanModel())
    np.testing.assert_allclose(A, PRINTED_A, atol=1e-4)       # printed to 4 decimals
    np.testing.assert_allclose(B, PRINTED_B, atol=1e-4)
    poles = np.sort_complex(np.linalg.eigvals(A))
    np.testing.assert_allclose(poles, np.sort_complex([0, -3.243, -0.680 + 0.222j, -0.680 - 0.222j]),
                               atol=1e-3)


def test_linearisation_does_not_depend_on_fin_mode():
    ideal, real = depth_plane_model(TaipanModel(ideal_fins=True)), depth_plane_model(TaipanModel())
    np.testing.assert_array_equal(ideal[0], real[0])
    np.testing.assert_array_equal(ideal[1], real[1])


def test_calibration_puts_the_munk_moment_and_added_mass_coriolis_where_the_physics_says():
    """Lift-like coefficient = paper total - what C_A contributes at trim (Prestero's decomposition):
    Z_uq = Zq + Xudot, M_uw = Mw + (Zwdot - Xudot) (the Munk moment is destabilising, so the lift
    must supply more damping than the paper's total), M_uq = Mq + Zqdot."""
    model = TaipanModel()
    p, lift = model.vehicle.params, model.lift
    assert lift["zuw"] == pytest.approx(p["Zw"], rel=1e-6)
    assert lift["zuq"] == pytest.approx(p["Zq"] + p["Xudot"], rel=1e-6)
    assert lift["muw"] == pytest.approx(p["Mw"] + p["Zwdot"] - p["Xudot"], rel=1e-6)
    assert lift["muq"] == pytest.approx(p["Mq"] + p["Zqdot"], rel=1e-6)
    # Lateral mirrors vertical.
    assert (lift["yuv"], lift["yur"], lift["nuv"], lift["nur"]) == pytest.approx(
        (lift["zuw"], -lift["zuq"], -lift["muw"], lift["muq"]))


def test_linearisation_follows_the_model_not_stored_numbers():
    """Change the added mass: the lift recalibrates so Zw..Mq stay, and A moves exactly as the paper's
    structure with the new mass matrix says (nothing is read from a stored A)."""
    data = _vehicle_data()
    data["added_mass"]["Zwdot"]["value"] = -60.0
    model = TaipanModel(parse_vehicle(data))
    A, B = depth_plane_model(model)
    A_ref, B_ref = paper_structure(model.vehicle.params)
    np.testing.assert_allclose(A, A_ref, **NUMERIC)
    np.testing.assert_allclose(B, B_ref, **NUMERIC)
    assert abs(A[0, 0] - PRINTED_A[0, 0]) > 0.3


def test_surge_free_model_adds_the_m_zg_inertia_coupling():
    model = TaipanModel()
    p = model.vehicle.params
    A5, B5 = longitudinal_model(model)
    m, u0, zg = p["mass"], p["u0"], p["zg"]
    mass = np.array([[m - p["Xudot"], 0.0, m * zg],
                     [0.0, m - p["Zwdot"], -p["Zqdot"]],
                     [m * zg, -p["Mwdot"], p["Iy"] - p["Mqdot"]]])
    # Surge: d(Xuu u|u|)/du = 2 Xuu u0, thrust is rpm-only; Z and M do not depend on u at level trim.
    forces = np.array([[2 * p["Xuu"] * u0, 0.0, 0.0, 0.0, 0.0],
                       [0.0, p["Zw"], p["Zq"] + m * u0, 0.0, 0.0],
                       [0.0, p["Mw"], p["Mq"], -p["weight"] * zg, 0.0]])
    np.testing.assert_allclose(A5[:3], np.linalg.solve(mass, forces), **NUMERIC)
    np.testing.assert_allclose(A5[3:], [[0, 0, 1, 0, 0], [0, 1, 0, -u0, 0]], atol=1e-7)
    fins = [0.0, p["Zuu_delta"] * u0 ** 2, p["Muu_delta"] * u0 ** 2]
    np.testing.assert_allclose(B5[:3], np.linalg.solve(mass, fins), **NUMERIC)
    # Dropping the coupling recovers the decoupled model.
    A4, _ = depth_plane_model(model)
    assert 1e-3 < np.abs(A5[1:, 1:] - A4).max() < 0.05


def test_reduced_pitch_model_is_equation_3_1():
    model = TaipanModel()
    p = model.vehicle.params
    A3, B3 = pitch_model(model)
    inertia = p["Iy"] - p["Mqdot"]
    np.testing.assert_allclose(A3, [[p["Mq"] / inertia, -p["weight"] * p["zg"] / inertia, 0.0],
                                    [1.0, 0.0, 0.0], [0.0, -p["u0"], 0.0]], **NUMERIC)
    np.testing.assert_allclose(B3, [p["Muu_delta"] / inertia, 0.0, 0.0], **NUMERIC)


def test_yaw_model_mirrors_the_pitch_equation_without_its_restoring_term():
    # docs/controllers.md "Heading and speed hold": r_dot = -2.706 r - 0.885 delta_r on taipan2003.
    model = TaipanModel()
    p = model.vehicle.params
    A2, B2 = yaw_model(model)
    inertia = p["Iz"] - p["Mqdot"]      # Nrdot = Mqdot, Nr = Mq, N_delta = M_delta by the hull's symmetry
    np.testing.assert_allclose(A2, [[p["Mq"] / inertia, 0.0], [1.0, 0.0]], **NUMERIC)
    np.testing.assert_allclose(B2, [p["Muu_delta"] * p["u0"] ** 2 / inertia, 0.0], **NUMERIC)
    assert A2[0, 0] == pytest.approx(-2.706, abs=5e-4) and B2[0] == pytest.approx(-0.885, abs=5e-4)


@pytest.mark.parametrize("name", ["taipan2003", "taipan-physical"])
def test_lateral_model_is_the_depth_planes_mirror(name):
    """Sway-yaw is heave-pitch seen in a mirror on a vehicle whose lateral derivatives mirror the vertical
    ones: the cross terms change sign (a nose-up q heaves up, a nose-right r sways right), the rest do not."""
    model = TaipanModel(load_vehicle(name))
    A, B = lateral_model(model)
    A4, B4 = depth_plane_model(model)
    mirror = np.array([[1.0, -1.0], [-1.0, 1.0]])
    np.testing.assert_allclose(A[:2, :2], mirror * A4[:2, :2], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(B[:2], [-B4[0], B4[1]], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(A[2], [0.0, 1.0, 0.0], atol=1e-6)    # psi_dot = r, level
    assert np.all(A[:, 2] == 0.0) and B[2] == 0.0                    # the heading enters no force


def _vehicle_data():
    import tomllib
    return tomllib.loads(load_vehicle().path.read_text())


def test_physical_vehicle_calibration_recovers_the_body_and_fin_lift_it_was_built_from():
    """taipan-physical's totals are body lift, fin lift and added-mass Coriolis terms
    (taipan_sitl.validation.derivation, docs/model.md §3a); the calibration, removing the Coriolis part, must
    give back body + fin lift (to the file's 6 significant digits)."""
    from taipan_sitl.validation.derivation import C_YDB, RHO, TAIPAN_GEOMETRY, Hull, derive

    lift = TaipanModel("taipan-physical").lift
    g, d = TAIPAN_GEOMETRY, derive(TAIPAN_GEOMETRY)
    fin_z, x_f = d["Zuu_delta"][0], Hull(g).fin_x
    body_z = -0.5 * RHO * g.diameter ** 2 * C_YDB
    assert lift["zuw"] == pytest.approx(body_z + fin_z, rel=1e-4)
    assert lift["zuq"] == pytest.approx(-x_f * fin_z, rel=1e-4)
    assert lift["muw"] == pytest.approx(-d["_x_cp"][0] * body_z - x_f * fin_z, rel=1e-4)
    assert lift["muq"] == pytest.approx(x_f * x_f * fin_z, rel=1e-4)
