"""The autopilot's estimator choice (`taipan-autopilot --estimator`), by name, built from the parameter
table and rebuilt from a run record: the one place that knows both estimators.

- ``sensors`` (the default): `autopilot.estimation.navigation.SensorEstimator` on HIL_SENSOR and the DVL, what
a
  vehicle has; its cruise-speed prior is the autopilot's SPD_CRUISE.
- ``truth``: `autopilot.estimation.truth_estimator.GroundTruthEstimator` on the simulator's truth ODOMETRY, as
the paper
  (OCEANS 2003) observes the state; the paper scenario and the golden logs use it.
"""
from __future__ import annotations

from typing import Any, Mapping, Protocol

from autopilot.estimation.observation import Observation
from autopilot.estimation.sensor_health import SensorHealth
from autopilot.estimation.sim_samples import Sample
from autopilot.estimation.truth_estimator import GroundTruthEstimator
from autopilot.estimation.navigation import SensorEstimator
from autopilot.estimation.sensor_fit import DEFAULT_FIT, FITS

class Estimator(Protocol):
    """What the core needs of an estimator; both of the above are ones."""
    observation: Observation | None   # the latest estimate (None before the first)
    rejected: int                      # samples refused (out of range, non-finite, absurd timestamps)
    cruise_speed: float                # m/s: the forward-speed prior where nothing measures it

    @property
    def health(self) -> SensorHealth | None:
        """The sensors' health and its texts; None: no sensors to watch."""

    def update(self, sample: Sample | None) -> bool:
        """Take one sample (autopilot.estimation.sim_samples: the core's, of the sim link's messages); True if
        the observation changed. A kind it does not use is ignored."""

    def reset(self) -> None:
        """A new run of the simulator (its clock back at 0)."""


SENSORS, TRUTH = "sensors", "truth"
NAMES = (SENSORS, TRUTH)
DEFAULT = SENSORS       # taipan-autopilot's --estimator
UNRECORDED = TRUTH      # what a run record written before the choice existed ran


def build(name: str, table_values: Mapping[str, float] | None = None, params: Mapping | None = None,
          fit: str = DEFAULT_FIT, start_depth: float | None = None):
    """The estimator `name`; `params` (a run record's) rebuild it exactly, else the sensor fit `fit`
    (autopilot.estimation.sensor_fit.FITS) with the cruise speed from `table_values["SPD_CRUISE"]` and the
    known start depth (None: a start at the surface, or reported). ValueError on an unknown name or value."""
    if name == "truth":
        if params:
            raise ValueError(f"estimator 'truth' takes no parameters, got {sorted(params)}")
        return GroundTruthEstimator()
    if name == "sensors":
        if params is not None:
            try:
                return SensorEstimator(**params)
            except TypeError as exc:   # an unknown keyword: a record this autopilot cannot rebuild
                raise ValueError(f"estimator 'sensors' parameters refused: {exc}") from None
        if fit not in FITS:
            raise ValueError(f"unknown sensor fit {fit!r} (expected one of {', '.join(FITS)})")
        kwargs: dict[str, Any] = dict(FITS[fit], start_depth=start_depth)   # checked by SensorEstimator
        if table_values is not None and "SPD_CRUISE" in table_values:
            kwargs["cruise_speed"] = table_values["SPD_CRUISE"]
        return SensorEstimator(**kwargs)
    raise ValueError(f"unknown estimator {name!r} (expected one of {', '.join(NAMES)})")


def params_of(estimator) -> dict:
    """What rebuilds it (`build(name, params=...)`): {} for truth."""
    return estimator.params() if isinstance(estimator, SensorEstimator) else {}
