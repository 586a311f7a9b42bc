"""The describing function's prediction beside the simulated limit cycle (docs/controllers.md "Limit cycles
predicted"): the fin_play scenario's cases run in process on the exact state, each with what
taipan.design.limit_cycles predicts for it. `python -m taipan.design.limit_cycle_check` prints the table.

Apart from limit_cycles because it runs the in-process loop (taipan.comparison.inprocess), which takes the
designed gains (taipan.design.gains), which use limit_cycles: one module both ways would be an import cycle.
"""
from __future__ import annotations

import numpy as np

from taipan.design.harmonic import Loop
from taipan.design.limit_cycles import Actuator, predict, surface_hz
from taipan_sitl.files.vehicle import Vehicle

CASES = (("twisting_i", True, 20.0), ("supertwisting_i", True, 20.0), ("twisting_i", False, 20.0),
         ("supertwisting_i", False, 20.0), ("twisting_i", True, 40.0), ("supertwisting_i", True, 40.0))
SIM_S, TAIL_S = 90.0, 30.0   # a run's length and the tail judged (the cycle settled from ~30 s)


def simulated(tr) -> tuple[float, float]:
    """(the fin's half peak-to-peak over the last TAIL_S, deg; the dominant frequency of its spectrum, Hz)."""
    tail = tr.t >= tr.t[-1] - TAIL_S
    fin = np.degrees(tr.delta_s[tail])
    spectrum = np.abs(np.fft.rfft((fin - fin.mean()) * np.hanning(fin.size)))
    freqs = np.fft.rfftfreq(fin.size, tr.t[1] - tr.t[0])
    return float(np.ptp(fin)) / 2.0, float(freqs[int(np.argmax(spectrum[1:])) + 1])


def compare_case(vehicle: Vehicle, law: str, with_play: bool, delay_ms: float) -> dict:
    """One case of the fin_play scenario on the exact state (no sensor noise: the cycle the loop makes):
    predicted and simulated amplitude and frequency."""
    from dataclasses import replace

    from autopilot.laws.controllers import make_controller
    from taipan.comparison.inprocess import DEFAULT_RATE_HZ, delay_periods, make_plant, run_one
    from taipan.comparison.scenarios import get_scenario

    base = get_scenario("fin_play")
    env = base.environment if with_play else replace(base.environment, fin_backlash_deg=0.0, fin_deadband_deg=0.0)
    scenario = replace(base, sensors=None, estimator="truth", environment=env, delay_ms=delay_ms, duration_s=SIM_S)
    plant = make_plant(vehicle, scenario, "saturated")
    params = {**make_controller(law, DEFAULT_RATE_HZ).params, **plant.gains}
    loop = Loop.of(vehicle, params, delay_periods(delay_ms, DEFAULT_RATE_HZ), DEFAULT_RATE_HZ)
    p = predict(law, params, loop, Actuator.of(plant.model), min_hz=surface_hz(loop))
    amplitude, frequency = simulated(run_one(plant, scenario, law, "saturated"))
    return {"law": law, "play": with_play, "delay_ms": delay_ms, "predicted_deg": p.fin_amplitude_deg,
            "predicted_hz": p.frequency_hz, "simulated_deg": amplitude, "simulated_hz": frequency,
            "sigma_amplitude": p.sigma_amplitude}


def main() -> None:
    from taipan_sitl.files.vehicle import load_vehicle

    vehicle = load_vehicle("taipan2003")
    print("| law | play | delay (ms) | fin, predicted / simulated (deg) | error "
          "| frequency, predicted / simulated (Hz) |")
    print("|---|---|---|---|---|---|")
    for law, with_play, delay in CASES:
        r = compare_case(vehicle, law, with_play, delay)
        err = r["predicted_deg"] / r["simulated_deg"] - 1.0
        print(f"| {law} | {'yes' if with_play else 'no'} | {delay:g} | {r['predicted_deg']:.2f} / "
              f"{r['simulated_deg']:.2f} | {100 * err:+.0f} % | {r['predicted_hz']:.2f} / {r['simulated_hz']:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
