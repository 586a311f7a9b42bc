"""An autopilot Observation from the few fields a test sets; the others: at the origin, level, at rest."""
from autopilot.observation import Observation

AT_REST = Observation(time_usec=0, north=0.0, east=0.0, depth=0.0, roll=0.0, pitch=0.0, yaw=0.0, u=0.0,
                      v=0.0, w=0.0, p=0.0, q=0.0, r=0.0, quaternion=(1.0, 0.0, 0.0, 0.0))


def observation(**fields) -> Observation:
    return AT_REST._replace(**fields)
