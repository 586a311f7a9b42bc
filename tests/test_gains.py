"""taipan.design.gains: every law designed for a vehicle, as the paper designs its own, checked against the
targets and conditions it claims (docs/controllers.md "Designed for any vehicle")."""
from __future__ import annotations

import numpy as np
import pytest

from autopilot.laws import design
from autopilot.laws.controllers import CONTROLLERS, PAPER_K, PAPER_S
from autopilot.parameters.param_file import read_parm, write_parm
from autopilot.parameters.params import make_param_table
from designs import DEFAULT_HEADING, design_of
from taipan.design import gains
from taipan_sitl.dynamics.linearize import depth_plane_model, lateral_model, pitch_model
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import list_vehicles, load_vehicle

# One worker designs the three vehicles once for both modules (tests/designs.py): ~2 s a vehicle a worker.
pytestmark = pytest.mark.xdist_group("design")

VEHICLES = [v for v in ("taipan2003", "taipan-physical", "remus100") if v in list_vehicles()]


@pytest.fixture(scope="module", params=VEHICLES)
def designed(request):
    vehicle = load_vehicle(request.param)
    return vehicle, design_of(vehicle)


def test_pd_and_smc_place_the_paper_poles_on_the_vehicles_own_linearisation(designed):
    vehicle, laws = designed
    p = laws["params"]
    model = TaipanModel(vehicle)
    A, B = depth_plane_model(model)
    A3, B3 = pitch_model(model)
    K = [p[f"SMC_K{i}"] for i in range(1, 5)]
    S = np.array([p[f"SMC_S{i}"] for i in range(1, 5)])
    assert np.sort(design.closed_loop_poles(A, B, K).real) == pytest.approx([-0.7, -0.6, -0.5, 0.0], abs=1e-6)
    assert np.abs(S @ (A - np.outer(B, K))).max() < 1e-6          # S is the surface's left null vector
    assert S @ B > 0.0 and abs(S[0]) == 1.0                        # oriented for the laws' sign
    pitch = design.pitch_closed_loop_poles(A3, B3, p["PD_G2"], p["PD_G3"])
    assert pitch == pytest.approx([-3 + 2j, -3 - 2j], abs=1e-6)
    assert p["PD_SWAP_G23"] == 0.0                                 # designed in the paper's own order
    Aa, Ba = design.augment_with_integral(A, B)
    K5 = [p[f"SMCI_K{i}"] for i in range(1, 6)]
    assert np.sort(design.closed_loop_poles(Aa, Ba, K5).real) == pytest.approx([-0.7, -0.6, -0.5, -0.4, 0.0],
                                                                                abs=1e-5)
    pid = design.pid_closed_loop_poles(A, B, p["PID_G1"], p["PD_G2"], p["PD_G3"], p["PID_KI"])
    assert pid.real.max() < -0.2


def test_twisting_and_super_twisting_satisfy_levants_conditions_with_the_computed_bounds(designed):
    vehicle, laws = designed
    # Levant's gains as designed; the ones flown are bounded by their limit cycle (tests/test_integral_design.py)
    p, b = {**laws["params"], **laws["report"]["levant_gains"]}, laws["report"]["bounds"]
    gm, gM, phi, s0 = b["gamma_m"], b["gamma_M"], b["phi"], b["s0"]
    assert 0.0 < gm <= gM and phi > 0.0 and s0 > 0.0
    vm, vM = p["TW_VM"], p["TW_VMAX"]
    assert vM > vm and vm > 4 * gM / s0 and vm > phi / gm and gm * vM - phi > gM * vm + phi
    w, lam, rho = p["ST_W"], p["ST_LAMBDA"], p["ST_RHO"]
    assert w > phi / gm and w > phi and 0 < rho <= 0.5
    assert lam ** 2 >= 4 * phi * gM * (w + phi) / (gm ** 3 * (w - phi))
    assert all(laws["report"]["twisting_conditions"].values())
    assert all(laws["report"]["super_twisting_conditions"].values())
    # the linearisation's S^T B lies within the envelope's range of d sigma_dot / d u
    assert gm <= laws["report"]["StB"] <= gM


def test_the_bounds_come_from_the_model_not_the_linear_part():
    """On the linear model phi is 0 (S^T (A - B K) = 0); the nonlinear model's cross-flow, Munk and
    speed terms and the trims make it > 0, and the fin force ~ u^2 spreads gamma over the speed band."""
    vehicle = load_vehicle("taipan-physical")
    laws = design_of(vehicle)
    K = [laws["params"][f"SMC_K{i}"] for i in range(1, 5)]
    S = [laws["params"][f"SMC_S{i}"] for i in range(1, 5)]
    narrow = gains.surface_bounds(vehicle, K, S, gains.Envelope(w=1e-3, q=1e-3, theta=1e-3, speed=(1.0,),
                                                                 trims=(0.0,), samples=3))
    wide = laws["report"]["bounds"]
    assert narrow.phi < 0.05 * wide["phi"]
    assert narrow.gamma_M / narrow.gamma_m < 1.01 < wide["gamma_M"] / wide["gamma_m"]


def test_taipan2003_keeps_the_paper_gains_and_designs_them_back():
    vehicle = load_vehicle("taipan2003")
    assert gains.designed_params(vehicle) == {}
    p = design_of(vehicle)["params"]
    # measured K 8.3e-6, S 1.13e-5: the printed digits' own rounding (half a unit of 2.4572's last digit is
    # 2e-5 of it)
    assert design.relative_error([p[f"SMC_K{i}"] for i in range(1, 5)], PAPER_K) < 1e-5
    assert design.relative_error([p[f"SMC_S{i}"] for i in range(1, 5)], PAPER_S) < 2e-5
    assert gains.designed_params(load_vehicle("taipan-physical"))["SMC_S1"] == 1.0


def test_the_heading_gains_hold_the_sway_yaw_loop_that_taipan2003s_gains_leave_unstable(designed):
    vehicle, laws = designed
    p, report = laws["params"], laws["report"]
    assert np.sort([re for re, _ in report["heading_poles"]]) == pytest.approx([-2.0, -0.89])
    A, B = lateral_model(TaipanModel(vehicle))
    poles = design.heading_closed_loop_poles(A, B, p["HDG_KP"], p["HDG_KD"])
    assert poles.real.max() < -0.3                   # the yaw model's poles, moved by sway but all stable
    np.testing.assert_allclose([[z.real, z.imag] for z in poles], report["heading_lateral_poles"], atol=1e-9)
    borrowed = design.heading_closed_loop_poles(A, B, DEFAULT_HEADING["HDG_KP"], DEFAULT_HEADING["HDG_KD"]).real.max()
    if vehicle.name == "remus100":
        assert borrowed > 0.2                        # 0.24 +- 1.58j: the 0.25 Hz cycle the fins limit
    else:
        assert borrowed < 0.0


def test_the_parm_file_of_a_design_loads_into_the_autopilot_and_every_law(tmp_path, designed):
    vehicle, laws = designed
    path = write_parm(tmp_path / "v.parm", laws["params"], comments=["test"])
    values = read_parm(path)
    assert values == laws["params"]
    table = make_param_table()
    table.set_many(values)                      # every name known, every range and rule accepted
    for cls in CONTROLLERS.values():
        cls(**{q.name: table.get(q.name) for q in cls.PARAMS})
