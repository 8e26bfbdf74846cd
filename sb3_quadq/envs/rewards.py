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

The joint tasks (``LaneChangeJoint-v0``, ``RampMergeJoint-v0``; both directions learned) sum the two columns: each
task's own terms plus the other direction's, the time term once (:func:`lane_change_joint_reward`,
:func:`ramp_merge_joint_reward`). Their extra weights:

- ``"yaw_acceleration"`` / ``"acceleration"``: w_c1 of each axis (the single-direction tasks' ``"action"``).
- ``"headway"`` = w_s1 of the joint lane change: f_s1 = |Δd_lng − Δd*_lng| to the effective leader with Δd* the safe
  headway s0 + v·T_h, counted only inside it (a larger gap is no safety concern) [m].
- ``"speed"`` (joint lane change, not in Table 1): |v_ref − v| [m/s], the longitudinal error the merge's slot
  tracking has built in; without it a crawl costs the longitudinal direction nothing.
- ``"lateral_deviation"`` / ``"yaw_rate"`` in the joint merge: f_s2 and f_c2 of the lane change, on the offset from
  the lateral target lane (ramp, acceleration lane, then the main lane) [m] and the yaw rate [rad/s].

Every term is a penalty (reward ≤ 0). ``safety``, ``comfort`` and ``efficiency`` are the signed, weighted
parts; the step reward is their sum plus a terminal penalty on the step an episode ends badly.
"""

from __future__ import annotations

LANE_CHANGE_WEIGHTS = {"lateral_deviation": 0.05, "action": 0.5, "yaw_rate": 2.0, "time": 0.05}
RAMP_MERGE_WEIGHTS = {"gap_distance": 0.01, "action": 0.5, "time": 0.05}
LANE_CHANGE_JOINT_WEIGHTS = {"lateral_deviation": 0.05, "yaw_acceleration": 0.5, "yaw_rate": 2.0, "headway": 0.01,
                             "acceleration": 0.5, "speed": 0.15, "time": 0.05}  # fmt: skip
RAMP_MERGE_JOINT_WEIGHTS = {"gap_distance": 0.01, "lateral_deviation": 0.05, "acceleration": 0.5,
                            "yaw_acceleration": 0.5, "yaw_rate": 2.0, "time": 0.05}  # fmt: skip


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


def lane_change_joint_reward(
    lateral_deviation: float, yaw_acceleration: float, yaw_rate: float, headway_shortfall: float, acceleration: float,
    speed_error: float, dt: float, weights: dict[str, float],
) -> dict[str, float]:
    """Both columns for the lane change with learned speed:
    −w_s2 |Δd_lt| − w_s1 |Δd_lng − Δd*_lng| − w_c1 |a_lt| − w_c2 |ω| − w_c1' |a_lg| − w_v |v_ref − v| − w_t |Δt|.

    :param lateral_deviation: Δd_lt, lateral distance to the target-lane centre [m]
    :param yaw_acceleration: a_lt, the applied yaw acceleration [rad/s²]
    :param yaw_rate: ω [rad/s]
    :param headway_shortfall: how far inside the safe headway to the effective leader the ego is, ≥ 0 [m]
    :param acceleration: a_lg, the applied longitudinal acceleration [m/s²]
    :param speed_error: v_ref − v [m/s]
    :param dt: Δt, the step interval [s]
    :param weights: ``LANE_CHANGE_JOINT_WEIGHTS``-style dict
    :return: ``{"safety", "comfort", "efficiency"}``
    """
    lateral = lane_change_reward(lateral_deviation, yaw_acceleration, yaw_rate, dt,
                                 {**weights, "action": weights["yaw_acceleration"]})  # fmt: skip
    return {
        "safety": lateral["safety"] - float(weights["headway"] * abs(headway_shortfall)),
        "comfort": lateral["comfort"] - float(weights["acceleration"] * abs(acceleration)),
        "efficiency": lateral["efficiency"] - float(weights["speed"] * abs(speed_error)),
    }


def ramp_merge_joint_reward(
    gap_distances: list[float], lateral_deviation: float, acceleration: float, yaw_acceleration: float, yaw_rate: float,
    dt: float, weights: dict[str, float],
) -> dict[str, float]:
    """Both columns for the merge with learned steering:
    −w_s1 Σ |Δd_lng − Δd*_lng| − w_s2 |Δd_lt| − w_c1 |a_lg| − w_c1' |a_lt| − w_c2 |ω| − w_t |Δt|.

    :param gap_distances: the f_s1 arguments of :func:`ramp_merge_gap_features` [m]
    :param lateral_deviation: Δd_lt, lateral distance to the lateral target lane's centre [m]
    :param acceleration: a_lg, the applied longitudinal acceleration [m/s²]
    :param yaw_acceleration: a_lt, the applied yaw acceleration [rad/s²]
    :param yaw_rate: ω [rad/s]
    :param dt: Δt, the step interval [s]
    :param weights: ``RAMP_MERGE_JOINT_WEIGHTS``-style dict
    :return: ``{"safety", "comfort", "efficiency"}``
    """
    longitudinal = ramp_merge_reward(gap_distances, acceleration, dt, {**weights, "action": weights["acceleration"]})
    return {
        "safety": longitudinal["safety"] - float(weights["lateral_deviation"] * abs(lateral_deviation)),
        "comfort": longitudinal["comfort"]
        - float(weights["yaw_acceleration"] * abs(yaw_acceleration) + weights["yaw_rate"] * abs(yaw_rate)),
        "efficiency": longitudinal["efficiency"],
    }
