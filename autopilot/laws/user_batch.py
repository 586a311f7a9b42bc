"""A user's law (autopilot.laws.user_laws) over a campaign's N members, with autopilot.laws.batch_laws'
`BatchDepthHold` interface: batched when the class offers ``step_batch(x, z_ref)`` (x four arrays (N,),
one instance holding every member's state), member by member otherwise (N instances, each stepped on
floats, as the autopilot steps one). The heading, speed and reference equations are the scalar law's
own functions on arrays, as in autopilot.laws.batch_laws."""
from __future__ import annotations

from typing import Any

import numpy as np

from autopilot.laws.batch_laws import ARRAY, BATCHED, BatchDepthHold
from autopilot.laws.depth_hold import DepthHold, heading_command, reference_step, speed_command
from autopilot.laws.user_laws import UserLaw, as_output


def batch_hold(hold: DepthHold, n: int):
    """The batched form of ``hold`` over ``n`` members: the built-in laws' BatchDepthHold, or UserBatch."""
    if hold.controller.NAME in BATCHED:
        return BatchDepthHold(hold, n)
    if isinstance(hold.controller, UserLaw):
        return UserBatch(hold, n)
    raise ValueError(f"no batched form of controller {hold.controller.NAME!r}")


class UserBatch:
    def __init__(self, hold: DepthHold, n: int):
        self.hold, self.n = hold, int(n)
        if not isinstance(hold.controller, UserLaw):
            raise ValueError(f"controller {hold.controller.NAME!r} is not a user's law")
        self.controller = hold.controller
        self.p = hold.params
        self.dt = self.controller.dt
        self.batched = callable(getattr(self.controller.LAW, "step_batch", None))
        self.reset()

    def reset(self) -> None:
        c = self.controller
        # the user's one instance (batched: step_batch) or N UserLaws
        self.laws: Any = c.fresh() if self.batched else [type(c)(rate_hz=c.rate_hz, **c.params) for _ in range(self.n)]
        self.ref: tuple[np.ndarray, np.ndarray] | None = None

    def step(self, w, q, theta, z, psi, r, u, depth, heading=0.0):
        delta_r = heading_command(self.p, psi, r, heading)
        rpm = speed_command(self.p, self.hold.cruise_rpm, self.hold.cruise_speed, u)
        target = np.full(self.n, float(depth))
        if self.hold.reference_on:   # REF_MODE 1: the law tracks the reference's depth (DepthHold.step)
            if self.ref is None:
                self.ref = (np.array(z, dtype=float), np.zeros(self.n))
            z_r, w_r = self.ref
            self.ref = reference_step(self.p, self.dt, z_r, w_r, depth, ARRAY)
            target = self.ref[0]
        if self.batched:
            delta_s, sigma, switch = self._batched((w, q, theta, z), target)
        else:
            outs = [law.step((w[i], q[i], theta[i], z[i]), target[i]) for i, law in enumerate(self.laws)]
            delta_s, sigma, switch = (np.array(v, dtype=float) for v in zip(*outs))
        return delta_s, delta_r, rpm, sigma, switch

    def _batched(self, x, target):
        name = self.controller.NAME
        try:
            out = self.laws.step_batch(x, target)
        except Exception as exc:   # noqa: BLE001 - the user's code, in one line
            raise ValueError(f"{name}.step_batch raised {type(exc).__name__}: {exc}") from None
        parts = out if isinstance(out, tuple) else (out, 0.0, 0.0)
        if len(parts) != 3:
            as_output(name, out)   # raises, worded as for one member
        # Not checked finite: a member that blows up goes on with the trim command
        # (taipan.campaigns.campaign_sim).
        return tuple(np.broadcast_to(np.asarray(v, dtype=float), (self.n,)).copy() for v in parts)
