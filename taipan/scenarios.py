"""Comparison scenarios: the paper's, and the robustness cases the paper's claims are really about.

Every scenario is the paper's step (u0 = 1 m/s, 0 -> 2 m, 60 s) with one thing changed. The controllers
always keep their nominal design (gains from the nominal vehicle, cruise rpm of the nominal vehicle):
only the plant or the measurements are off. Magnitudes and their reasons are beside each scenario.
"""
from __future__ import annotations

from dataclasses import dataclass

from taipan_sitl.environment import Environment
# HYDRO_KEYS: what a model of an AUV gets wrong (taipan_sitl.vehicle); the SITL scales the same ones.
from taipan_sitl.vehicle import HYDRO_KEYS, Vehicle  # noqa: F401  (re-exported for the scenarios' users)
from taipan_sitl.vehicle import scale_hydrodynamics as perturbed


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    derivative_scale: float = 1.0   # every HYDRO_KEYS coefficient of the plant times this
    vertical_current: float = 0.0   # m/s, earth-frame, > 0 downward
    pitch_moment: float = 0.0       # N m about body y, > 0 nose up
    noise_std: tuple[float, float, float, float] | None = None  # on observed (w, q, theta, z)
    seed: int = 0
    depth_step: tuple[float, float] = (0.0, 2.0)  # paper §II.B: initial depth 0 m, objective 2 m
    duration_s: float = 60.0                     # the paper's figures span 60 s

    @property
    def environment(self) -> Environment:
        """The plant's world: the current and the moment enter its equations (docs/model.md §8)."""
        return Environment(current_ned=(0.0, 0.0, self.vertical_current),
                           external_moment_body=(0.0, self.pitch_moment, 0.0))

    def plant_vehicle(self, vehicle: Vehicle) -> Vehicle:
        """The vehicle the plant uses in this scenario (the nominal one when nothing is perturbed)."""
        return perturbed(vehicle, self.derivative_scale) if self.derivative_scale != 1.0 else vehicle


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("paper", "the paper's scenario: nominal plant, no current, no disturbance, exact state"),
    # +-30 %: the usual spread between semi-empirical estimates and tank tests of AUV derivatives
    # (e.g. Prestero 2001's REMUS comparison), and DESIGN §3's calibrated-vs-geometric gap is larger still.
    Scenario("hydro_plus30", "plant hydrodynamic derivatives +30 %", derivative_scale=1.3),
    Scenario("hydro_minus30", "plant hydrodynamic derivatives -30 %", derivative_scale=0.7),
    # 0.05 m/s downward: 5 % of the cruise speed; strong for natural down-welling, and about the sink
    # rate of a vehicle trimmed 0.15 % heavy (0.6 N of a 392 N weight against Zw = -161 kg/s, DESIGN §3).
    Scenario("current", "constant vertical current 0.05 m/s downward", vertical_current=0.05),
    # 0.5 N m nose up: a 50 g payload mass 1 m ahead of the centre of buoyancy (0.05 x 9.81 x 1), a twelfth
    # of the stern planes' 6.1 N m at 20 deg and 1 m/s (Muu_delta = -17.43 kg/rad); 2 N m already leaves
    # the saturated vehicle unable to reach 2 m in 60 s (it dives at 3 cm/s).
    Scenario("pitch_moment", "constant pitch moment disturbance 0.5 N m nose up", pitch_moment=0.5),
    # w 0.02 m/s (DVL class), q 0.5 deg/s and theta 0.3 deg (MEMS AHRS at 50 Hz), z 0.01 m (1 mbar of a
    # pressure sensor); white, Gaussian, one draw per control period from a seeded generator.
    Scenario("noise", "white Gaussian sensor noise on w, q, theta, z (seed 1)",
             noise_std=(0.02, 0.00873, 0.00524, 0.01), seed=1),
)}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
