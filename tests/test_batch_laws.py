"""The batched ALT_HOLD law (autopilot.batch_laws) against N scalar DepthHolds: bit for bit."""
import numpy as np
import pytest

from autopilot.batch_laws import BATCHED, BatchDepthHold
from autopilot.controllers import make_controller
from autopilot.depth_hold import DepthHold, Setpoint
from autopilot.observation import Observation

N, STEPS = 24, 300


def _inputs(rng):
    """Random states around a dive, with exact zeros now and then (sgn(0) and sigma = prev sigma)."""
    x = {"w": rng.normal(0, 0.1, N), "q": rng.normal(0, 0.1, N), "theta": rng.normal(0, 0.3, N),
         "z": rng.normal(1.5, 1.0, N), "psi": rng.uniform(-4, 4, N), "r": rng.normal(0, 0.1, N),
         "u": rng.normal(1.0, 0.05, N)}
    x["w"][rng.random(N) < 0.05] = 0.0
    return x


@pytest.mark.parametrize("name", BATCHED)
def test_batched_law_equals_scalar_laws_bit_for_bit(name):
    rng = np.random.default_rng(sum(map(ord, name)))
    params = {"SMC_PHI": 0.05} if name == "smc" else {}   # a narrow boundary layer: tanh off its linear part
    scalars = [DepthHold(make_controller(name, 50.0, **params), 1200.0, 1.0) for _ in range(N)]
    batch = BatchDepthHold(DepthHold(make_controller(name, 50.0, **params), 1200.0, 1.0), N)
    for k in range(STEPS):
        x = _inputs(rng) if k % 7 != 1 else x   # every 7th step repeats the state: sigma_dot = 0
        depth = 2.0 if k < STEPS // 2 else 0.5
        got = batch.step(x["w"], x["q"], x["theta"], x["z"], x["psi"], x["r"], x["u"], depth, 0.0)
        for i, hold in enumerate(scalars):
            obs = Observation(0, 0.0, 0.0, x["z"][i], 0.0, x["theta"][i], x["psi"][i], x["u"][i], 0.0,
                              x["w"][i], 0.0, x["q"][i], x["r"][i], (1.0, 0.0, 0.0, 0.0))
            want = hold.step(obs, Setpoint(depth, 0.0))
            assert [float(g[i]) for g in got] == list(want), (name, k, i)


def test_batched_depth_hold_refuses_what_it_has_no_form_for():
    with pytest.raises(ValueError, match="no batched form of controller 'pid'"):
        BatchDepthHold(DepthHold(make_controller("pid"), 1200.0, 1.0), 3)
    with pytest.raises(ValueError, match="REF_MODE"):
        BatchDepthHold(DepthHold(make_controller("smc"), 1200.0, 1.0, REF_MODE=1.0), 3)
