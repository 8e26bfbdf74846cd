"""The envs' ``info`` keys that tooling reads: per-step traces and the driving metrics at the end of every episode.

:data:`TRACE_KEYS`, every step (floats): ``ego_x`` and ``ego_lateral`` [m] (along the road and from the start-lane
centre, left positive), ``ego_speed`` [m/s], ``ego_long_acc`` [m/s²], ``ego_yaw_rate`` [rad/s] (measured heading
change per step) and ``command`` (lane change: +1 left, -1 right, 0 none yet; ramp merge: 1 once the merge is
commanded).

:data:`METRIC_KEYS`, on the step an episode ends (evaluation and tuning read these keys):

- ``completion_time`` [s]: lane change, from the command to the moment the ego settled in the target lane;
  ramp merge, from the episode start to the successful merge. NaN when the task was not completed.
- ``mean_abs_long_acc`` / ``mean_abs_lat_acc`` [m/s²]: mean |longitudinal acceleration| (speed change per
  step) and mean |lateral acceleration| (centripetal, v·ω) over the episode.
- ``rms_jerk`` [m/s³]: RMS of the step-to-step change of the lateral acceleration (lane change) or of the
  longitudinal acceleration (ramp merge): the jerk of the task's controlled axis (the joint tasks: the axis of the
  task they extend, lateral for the lane change, longitudinal for the merge).
- ``rms_jerk_lateral`` / ``rms_jerk_longitudinal`` [m/s³]: the same for each axis, in every task.
- ``peak_yaw_rate`` [rad/s]: max |ω|.
- ``min_gap`` [m]: smallest bumper-to-bumper gap to a vehicle in the ego's lane or its target lane / gap
  (inf if there never was one).
- ``min_ttc`` [s]: smallest time-to-collision with such a vehicle, counted only while closing (inf if never).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import pairwise

TRACE_KEYS = ("ego_x", "ego_lateral", "ego_speed", "ego_long_acc", "ego_yaw_rate", "command")
METRIC_KEYS = (
    "completion_time",
    "mean_abs_long_acc",
    "mean_abs_lat_acc",
    "rms_jerk",
    "rms_jerk_lateral",
    "rms_jerk_longitudinal",
    "peak_yaw_rate",
    "min_gap",
    "min_ttc",
)


@dataclass
class EpisodeMetrics:
    """Accumulates the driving metrics of one episode.

    :param dt: step interval [s]
    :param jerk_axis: ``"lateral"`` or ``"longitudinal"``
    """

    dt: float
    jerk_axis: str = "longitudinal"
    completion_time: float = math.nan
    _long_acc: list[float] = field(default_factory=list)
    _lat_acc: list[float] = field(default_factory=list)
    peak_yaw_rate: float = 0.0
    min_gap: float = math.inf
    min_ttc: float = math.inf

    def record(self, long_acc: float, lat_acc: float, yaw_rate: float) -> None:
        """Record one step of the ego's motion."""
        self._long_acc.append(long_acc)
        self._lat_acc.append(lat_acc)
        self.peak_yaw_rate = max(self.peak_yaw_rate, abs(yaw_rate))

    def record_gap(self, gap: float, closing_speed: float) -> None:
        """Record a bumper gap [m] to a relevant vehicle and the speed [m/s] at which it shrinks."""
        self.min_gap = min(self.min_gap, gap)
        if closing_speed > 1e-6:
            self.min_ttc = min(self.min_ttc, max(gap, 0.0) / closing_speed)

    def rms_jerk(self, accelerations: list[float]) -> float:
        """RMS of the step-to-step change of ``accelerations`` [m/s³] (0 for fewer than two steps)."""
        jerks = [(b - a) / self.dt for a, b in pairwise(accelerations)]
        return float(math.sqrt(sum(j * j for j in jerks) / len(jerks))) if jerks else 0.0

    def summary(self) -> dict[str, float]:
        """The metrics under ``METRIC_KEYS``."""
        lateral, longitudinal = self.rms_jerk(self._lat_acc), self.rms_jerk(self._long_acc)
        n = max(len(self._long_acc), 1)
        return {
            "completion_time": float(self.completion_time),
            "mean_abs_long_acc": float(sum(abs(a) for a in self._long_acc) / n),
            "mean_abs_lat_acc": float(sum(abs(a) for a in self._lat_acc) / n),
            "rms_jerk": lateral if self.jerk_axis == "lateral" else longitudinal,
            "rms_jerk_lateral": lateral,
            "rms_jerk_longitudinal": longitudinal,
            "peak_yaw_rate": float(self.peak_yaw_rate),
            "min_gap": float(self.min_gap),
            "min_ttc": float(self.min_ttc),
        }
