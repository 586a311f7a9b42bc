"""The world the vehicle moves in: ballast trim, water current, a constant external load, the free surface.

`Environment()` is the paper's ideal world: neutral buoyancy, still water, no disturbance, no surface (the
vehicle is always fully submerged). `TaipanModel(vehicle, environment=...)` puts an environment into its
equations (docs/model.md §8 gives them and their sources). The environment has no water density: buoyancy
comes from the vehicle file's B (and the trim fraction), and the surface scales it by the submerged
fraction of the hull's volume, so density is the vehicle file's choice alone (through B).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

Vector = tuple[float, float, float]
ZERO: Vector = (0.0, 0.0, 0.0)

# Slices along the hull for the submerged volume at the surface: each section is a circle cut by the
# water line (a circular segment, exact), summed by the midpoint rule, so a level hull's volume is exact
# and a pitched one's is off by O(1/SURFACE_SLICES^2): 16 keeps it within 0.05 % of a 1024-slice sum up to
# 10 deg of pitch half out of the water (tests/test_environment.py; 8 slices: 0.08 %).
SURFACE_SLICES = 16


@dataclass(frozen=True)
class Environment:
    """Every field is validated at construction; a bad one raises ValueError naming it."""
    buoyancy_trim: float = 0.0          # B = B_file + trim W (B = W (1 + trim) for a neutral file); > 0 light
    current_ned: Vector = ZERO          # m/s, water velocity over the ground at z = 0, NED
    current_shear_ned: Vector = ZERO    # (m/s)/m: current(z) = current_ned + z current_shear_ned
    external_force_body: Vector = ZERO  # N, constant, body axes, through the origin (centre of buoyancy)
    external_moment_body: Vector = ZERO  # N m, constant, body axes
    surface: bool = False               # model the free surface at z = 0
    # The moving water (taipan_sitl.dynamics.waves, docs/model.md §8): off at their defaults, so a world file
    # or a log that does not name them has none.
    waves: Vector = ZERO                # (Hs m, Tp s, coming from deg clockwise from north); Hs = 0: none
    water_depth: float = math.inf       # m, the waves' dispersion and decay; inf: deep water
    current_gm: tuple = (0.0, 0.0, 0.0, 0.0)   # (sigma_n, sigma_e, sigma_d m/s, tau s): Gauss-Markov
    sea_seed: int = 0                   # the wave phases and the Gauss-Markov path
    # The water's density against rho_0, the sensor file's water_density (what the autopilot assumes):
    # (excess at the surface, excess below the pycnocline, as fractions; its depth m; its thickness m).
    density_profile: tuple = (0.0, 0.0, 0.0, 0.0)
    # The fins' play (taipan_sitl.dynamics.actuators): deg, full widths, 0 = off.
    fin_quantum_deg: float = 0.0
    fin_deadband_deg: float = 0.0
    fin_backlash_deg: float = 0.0

    def __post_init__(self):
        trim = _number("buoyancy_trim", self.buoyancy_trim)
        if not trim > -1.0:
            raise ValueError(f"buoyancy_trim must be > -1 (no buoyancy left at -1), got {trim}")
        object.__setattr__(self, "buoyancy_trim", trim)
        for name in ("current_ned", "current_shear_ned", "external_force_body", "external_moment_body"):
            object.__setattr__(self, name, _vector(name, getattr(self, name)))
        if not isinstance(self.surface, bool):
            raise ValueError(f"surface must be true or false, got {self.surface!r}")
        _check_sea(self)

    @classmethod
    def from_mapping(cls, data) -> "Environment":
        """From a TOML table or CLI dict: same keys as the fields; unknown keys are refused by name."""
        if not isinstance(data, dict):
            raise ValueError(f"environment must be a table of keys, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise ValueError(f"unknown environment key {key!r}; known: {', '.join(sorted(known))}")
        return cls(**data)

    @property
    def has_current(self) -> bool:
        return self.current_ned != ZERO or self.current_shear_ned != ZERO

    @property
    def has_load(self) -> bool:
        return self.external_force_body != ZERO or self.external_moment_body != ZERO

    @property
    def has_sea(self) -> bool:
        """Waves or a Gauss-Markov current: water that moves with time (taipan_sitl.dynamics.waves)."""
        return self.waves[0] > 0.0 or any(self.current_gm[:3]) or any(self.density_profile[:2])

    @property
    def has_fin_play(self) -> bool:
        return bool(self.fin_quantum_deg or self.fin_deadband_deg or self.fin_backlash_deg)

    def current_at(self, depth: float) -> Vector:
        """Water velocity over the ground at `depth` (m, positive down), NED, m/s."""
        (cn, ce, cd), (sn, se, sd) = self.current_ned, self.current_shear_ned
        return (cn + depth * sn, ce + depth * se, cd + depth * sd)


def _check_sea(env: Environment) -> None:
    waves = _vector("waves", env.waves)
    hs, tp, _ = waves
    if hs < 0.0 or (hs > 0.0 and not tp > 0.0):
        raise ValueError(f"waves must be (Hs >= 0 m, Tp > 0 s, from deg), got {waves}")
    object.__setattr__(env, "waves", waves)
    depth = env.water_depth
    if isinstance(depth, bool) or not isinstance(depth, (int, float)) or not depth > 0.0:
        raise ValueError(f"water_depth must be a number of m > 0 (inf: deep), got {depth!r}")
    object.__setattr__(env, "water_depth", float(depth))
    gm = env.current_gm
    if isinstance(gm, (str, bytes, dict)) or not hasattr(gm, "__len__") or len(gm) != 4:
        raise ValueError(f"current_gm must be 4 numbers (sigma_n, sigma_e, sigma_d, tau), got {gm!r}")
    gm = tuple(_number(f"current_gm[{i}]", x) for i, x in enumerate(gm))
    if min(gm[:3]) < 0.0 or (any(gm[:3]) and not gm[3] > 0.0):
        raise ValueError(f"current_gm must have sigmas >= 0 m/s and tau > 0 s, got {gm}")
    object.__setattr__(env, "current_gm", gm)
    if isinstance(env.sea_seed, bool) or not isinstance(env.sea_seed, int) or not 0 <= env.sea_seed < 2**63:
        raise ValueError(f"sea_seed must be an integer in [0, 2^63), got {env.sea_seed!r}")
    for name in ("fin_quantum_deg", "fin_deadband_deg", "fin_backlash_deg"):
        value = _number(name, getattr(env, name))
        if not 0.0 <= value <= 10.0:
            raise ValueError(f"{name} must be within [0, 10] deg, got {value}")
        object.__setattr__(env, name, value)
    prof = env.density_profile
    if isinstance(prof, (str, bytes, dict)) or not hasattr(prof, "__len__") or len(prof) != 4:
        raise ValueError(f"density_profile must be 4 numbers (surface excess, deep excess, depth m, "
                         f"thickness m), got {prof!r}")
    prof = tuple(_number(f"density_profile[{i}]", x) for i, x in enumerate(prof))
    if max(abs(prof[0]), abs(prof[1])) >= 0.1 or prof[2] < 0.0 or (prof[1] != prof[0] and not prof[3] > 0.0):
        raise ValueError(f"density_profile must have excesses within +-0.1, depth >= 0 and thickness > 0 m, "
                         f"got {prof}")
    object.__setattr__(env, "density_profile", prof)
    if env.has_sea and env.current_shear_ned != ZERO:
        raise ValueError("current_shear_ned must be zero with waves or a Gauss-Markov current (the "
                         "surface under a wave shifts the depth the shear is taken at; not modelled)")


def _number(name: str, value) -> float:
    # bool is an int subclass; a true/false where a number belongs is a typo.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def _vector(name: str, value) -> Vector:
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or len(value) != 3:
        raise ValueError(f"{name} must be 3 numbers, got {value!r}")
    x, y, z = (_number(f"{name}[{i}]", c) for i, c in enumerate(value))
    return x, y, z
