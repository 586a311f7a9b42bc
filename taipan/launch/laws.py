"""Which depth law a launch runs: a world's default, and a user's own law (autopilot.laws.user_laws) on its
way to the autopilot process, which loads it again by the source recorded here (an absolute path or
module:Class), so the child's working directory does not matter.

A world's default holds its depth: the paper's SMC where nothing pushes the vehicle steadily (the paper's
`ideal` world), its integral variant smc_i wherever something does (buoyancy, a current, an external
force or moment), since a law without integral action stops short of the setpoint by a steady
disturbance over its depth gain (13-28 cm in the realistic world, docs/controllers.md "Integral variants").
"""
from __future__ import annotations

from pathlib import Path

from autopilot.laws import user_laws
from autopilot.parameters.params import CONTROLLER_NAMES
from taipan.launch.processes import LaunchError

PAPER_DEFAULT, INTEGRAL_DEFAULT = "smc", "smc_i"


def default_controller(world: str) -> str:
    """The law `taipan run` and `taipan up` fly in `world` (a name or a .toml path) unless told."""
    from taipan_sitl.files.world import WorldError, load_world

    try:
        env = load_world(world).environment
    except WorldError as exc:
        raise ValueError(f"--world: {exc}") from None
    steady = (env.buoyancy_trim, *env.current_ned, *env.current_shear_ned, *env.external_force_body,
              *env.external_moment_body)
    return INTEGRAL_DEFAULT if any(v != 0.0 for v in steady) else PAPER_DEFAULT


def law_name(controller: str) -> str:
    """The registry name of a built-in law or of a user's (loaded here); ValueError in one line."""
    return controller if controller in CONTROLLER_NAMES else user_laws.load(controller)


def law_source(controller: str | None) -> str | None:
    """What the autopilot process loads for a user's law (its --controller); None for a built-in law
    (or none named)."""
    if controller is None or controller in CONTROLLER_NAMES:
        return None
    try:
        return user_laws.source(user_laws.load(controller))
    except ValueError as exc:
        raise LaunchError(str(exc)) from None


def controller_number(controller: str) -> int:
    """The autopilot's CTRL_TYPE for a law: a built-in's index; a user's law is the one the autopilot was
    started with, the first value after the built-ins (autopilot.laws.user_laws)."""
    if controller in CONTROLLER_NAMES:
        return CONTROLLER_NAMES.index(controller)
    law_source(controller)   # loads it, or says why not
    return len(CONTROLLER_NAMES)


def load_law_beside(spec: str, folder: Path) -> tuple[str, str]:
    """(name, source) of a user's law named in a file in `folder` (a campaign's): a relative
    path/to/file.py:Class is taken from there. ValueError in one line."""
    module, sep, cls = spec.rpartition(":")
    if sep and module.endswith(".py") and not Path(module).is_absolute():
        spec = f"{folder / module}:{cls}"
    name = user_laws.load(spec)
    return name, user_laws.source(name)
