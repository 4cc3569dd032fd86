"""The lag of shoal's tracker (the stand-in for the MRS MPC tracker), measured.

    python scripts/tracker_lag.py

Drives one agent with the paper's desired-position law ``p + v T + a T^2 / 2`` (10 Hz) for a
constant commanded acceleration ``a`` that switches on at t = 1 s, and compares its velocity
with the ideal vehicle's (which reaches every reference exactly): the lag is the time shift
``(v_ideal - v) / a`` once the response has settled, and the 63 % rise time of the
acceleration. Printed for the shipped damping (0.5 1/s; the ideal reference then follows
``v' = a - c v`` continuously, while the tracker applies ``c v`` once per control period, so a
few hundredths of a second of the difference are that discretisation) and without damping,
for a = 0.5 and 1 m/s^2 (below the 2 m/s^2 limit); docs/uvdar.md ("The MPC tracker's lag")
records the result.
"""

from __future__ import annotations

import numpy as np

from shoal.world.vehicles.base import VehicleState
from shoal.world.vehicles.tracker import TrackerConfig, TrackerVehicle

T, DT = 0.1, 0.01  # control period and physics step, s


def response(accel: float, damping: float, seconds: float = 4.0) -> dict[str, float]:
    """Lag (s) and 63 % rise time (s) of the tracker's response to a commanded ``accel``."""
    cfg = TrackerConfig(max_speed=2.0, max_acceleration=2.0, damping=damping)
    veh = TrackerVehicle(cfg, 1)
    state = VehicleState.at_rest(np.zeros((1, 3)))
    vel, acc = [], []
    steps = round(seconds / T)
    on = round(1.0 / T)
    for k in range(steps):
        a = np.array([[accel if k >= on else 0.0, 0.0, 0.0]])
        ref = state.position + state.velocity * T + 0.5 * a * T * T
        veh.set_reference(state, ref, T)
        for _ in range(round(T / DT)):
            state = veh.step(state, DT)
            vel.append(state.velocity[0, 0])
            acc.append(state.acceleration[0, 0])
    t = (np.arange(len(vel)) + 1) * DT
    v = np.array(vel)
    a_arr = np.array(acc)
    # the ideal vehicle with the same damping law: v' = a - c v from t = 1 s
    ideal = np.where(
        t > 1.0,
        (accel / damping) * (1 - np.exp(-damping * (t - 1.0))) if damping else accel * (t - 1.0),
        0.0,
    )
    settled = (t > 2.5) & (t < 3.0)
    lag = float(np.mean(ideal[settled] - v[settled])) / accel
    a_eff = accel - damping * v  # what the arc commands at that speed
    rise = t[np.argmax(a_arr >= 0.63 * a_eff)] - 1.0
    return {"lag_s": lag, "rise_63_s": float(rise)}


def main() -> None:
    for damping in (0.5, 0.0):
        for accel in (0.5, 1.0):
            r = response(accel, damping)
            print(
                f"damping {damping:.1f} 1/s, a = {accel:.1f} m/s^2: lag {r['lag_s']:.3f} s, "
                f"acceleration at 63 % after {r['rise_63_s']:.2f} s"
            )


if __name__ == "__main__":
    main()
