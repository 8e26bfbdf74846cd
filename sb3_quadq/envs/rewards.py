"""Table 1 of the paper: the reward of both tasks, side by side.

=========  ==========================  ===============================  ======  ===========  ==========
Table 1    Lane change                 Ramp merge                       weight  Lane change  Ramp merge
=========  ==========================  ===============================  ======  ===========  ==========
f_s1       None                        Σ_{lead, lag} |Δd_lng − Δd*_lng|  w_s1    None         0.01
f_s2       |Δd_lt|                     None                             w_s2    0.05         None
f_c1       |a_lt|                      |a_lg|                           w_c1    0.5          0.5
f_c2       |ω|                         None                             w_c2    2.0          None
f_t        |Δt|                        |Δt|                             w_t     0.05         0.05
=========  ==========================  ===============================  ======  ===========  ==========

Config keys of ``reward_weights`` and the symbol each one is:

- ``"gap_distance"`` = w_s1 (ramp merge): on the longitudinal distances [m] from the ego to the leading and
  lagging vehicle of the target gap (eq. 9 sums over the L adjacent vehicles that exist), measured from the
  target slot (:func:`ramp_merge_gap_features`): Δd*_lng is the distance that vehicle would have from an ego in
  the slot, so f_s1 is 0 in the slot and grows linearly in both directions (``RampMerge-v0``: Table 1's plain
  |Δd_lng|; why v1 measures from the slot: docs/environments.md, "Reward").
- ``"lateral_deviation"`` = w_s2 (lane change): on the lateral distance [m] to the target-lane centre line.
- ``"action"`` = w_c1 (both): on the physical action, yaw acceleration [rad/s²] / longitudinal acceleration [m/s²].
- ``"yaw_rate"`` = w_c2 (lane change): on the yaw rate [rad/s].
- ``"time"`` = w_t (both): on the step interval Δt [s].

Every term is a penalty (reward ≤ 0). ``safety``, ``comfort`` and ``efficiency`` are the signed, weighted
parts; the step reward is their sum plus a terminal penalty on the step an episode ends badly.
"""

from __future__ import annotations

LANE_CHANGE_WEIGHTS = {"lateral_deviation": 0.05, "action": 0.5, "yaw_rate": 2.0, "time": 0.05}
RAMP_MERGE_WEIGHTS = {"gap_distance": 0.01, "action": 0.5, "time": 0.05}


def lane_change_reward(
    lateral_deviation: float, yaw_acceleration: float, yaw_rate: float, dt: float, weights: dict[str, float]
) -> dict[str, float]:
    """Table 1, lane change: −w_s2 |Δd_lt| − w_c1 |a_lt| − w_c2 |ω| − w_t |Δt|.

    :param lateral_deviation: Δd_lt, lateral distance to the target-lane centre [m]
    :param yaw_acceleration: a_lt, the applied (clipped) yaw acceleration [rad/s²]
    :param yaw_rate: ω [rad/s]
    :param dt: Δt, the step interval [s]
    :param weights: ``LANE_CHANGE_WEIGHTS``-style dict
    :return: ``{"safety", "comfort", "efficiency"}``
    """
    return {
        "safety": -float(weights["lateral_deviation"] * abs(lateral_deviation)),
        "comfort": -float(weights["action"] * abs(yaw_acceleration) + weights["yaw_rate"] * abs(yaw_rate)),
        "efficiency": -float(weights["time"] * abs(dt)),
    }


def ramp_merge_gap_features(gap_distances: list[float], slot_distances: list[float] | None = None) -> list[float]:
    """The arguments of f_s1 = |·|, one per existing vehicle of the target gap.

    :param gap_distances: Δd_lng, vehicle x minus ego x, for the gap's lead and lag that exist [m]
    :param slot_distances: Δd*_lng, vehicle x minus the target slot's x, in the same order; ``None`` gives
        Table 1's plain Δd_lng (``RampMerge-v0``)
    :return: Δd_lng − Δd*_lng per vehicle (the ego's distance from the slot, once per vehicle), or Δd_lng
    """
    if slot_distances is None:
        return list(gap_distances)
    return [d - d_slot for d, d_slot in zip(gap_distances, slot_distances, strict=True)]


def ramp_merge_reward(
    gap_distances: list[float], acceleration: float, dt: float, weights: dict[str, float]
) -> dict[str, float]:
    """Table 1, ramp merge: −w_s1 Σ_{lead, lag} |Δd_lng − Δd*_lng| − w_c1 |a_lg| − w_t |Δt|.

    :param gap_distances: the f_s1 arguments of :func:`ramp_merge_gap_features`, one per existing vehicle of the
        target gap [m]
    :param acceleration: a_lg, the applied (clipped) longitudinal acceleration [m/s²]
    :param dt: Δt, the step interval [s]
    :param weights: ``RAMP_MERGE_WEIGHTS``-style dict
    :return: ``{"safety", "comfort", "efficiency"}``
    """
    return {
        "safety": -float(weights["gap_distance"] * sum(abs(d) for d in gap_distances)),
        "comfort": -float(weights["action"] * abs(acceleration)),
        "efficiency": -float(weights["time"] * abs(dt)),
    }
