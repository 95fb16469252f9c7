"""The paper's published figures (SPEC 8), to stand beside ours. Means with standard deviations
in brackets for the waypoint table; completion time as mean and 95% confidence half-width."""

from __future__ import annotations

WAYPOINT = {
    "fully-learned": {"success_rate": 1.0, "settling_time": (6.21, 4.38), "horizontal_error": (0.022, 0.011), "vertical_error": (0.016, 0.008)},
    "cascade": {"success_rate": 0.935, "settling_time": (11.35, 2.23), "horizontal_error": (0.057, 0.036), "vertical_error": (0.040, 0.026)},
    "pose-pid": {"success_rate": 100 / 105, "settling_time": (11.05, 0.99), "horizontal_error": (0.039, 0.025), "vertical_error": (0.027, 0.017)},
}
"""Waypoint experiment, 100 successful runs per controller [paper Table 8]."""

PAYLOAD = {
    "fully-learned": {"success_rate": 0.658, "completion_time": (9.470, 1.713)},
    "cascade": {"success_rate": 0.413, "completion_time": (13.364, 4.370)},
    "pose-pid": {"success_rate": 0.490, "completion_time": (25.319, 1.250)},
}
"""Payload course with disturbances [paper Table 9]."""

FIXED_VEHICLE_RUNS = {"runs": 10, "complete_disturbed": 0, "complete_undisturbed": 9}
"""Fixed-vehicle SAC: of 10 runs, none completes the payload course with disturbances, 9 do
without them [paper 5.1]."""
