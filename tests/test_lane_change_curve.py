"""LaneChange-v0 with its optional curve (issue 10, part 5b): the road, the control error and the traffic on it.

The scripted PD is the one of tests/test_envs.py (``sb3_quadq.envs.reference_policies.pd_action`` with the lane change's
gains). These tests are in their own file so that they do not touch test_envs.py while the ramp merge's tests change.
"""

import gymnasium as gym
import numpy as np
import pytest
from highway_env.road.lane import CircularLane, StraightLane

import sb3_quadq  # noqa: F401  (registers the envs)
from sb3_quadq.envs import LaneChangeEnv
from sb3_quadq.envs.lane_change import LANE_WIDTH
from sb3_quadq.envs.reference_policies import PD_GAINS, pd_action
from sb3_quadq.envs.traffic import TrafficVehicle

GAINS = PD_GAINS[LaneChangeEnv]
LEFT = {"curve_radius": 200.0}  # from 100 m to 300 m along the start lane: the lane change happens on the curve
RIGHT = {"curve_radius": 150.0, "curve_direction": "right", "curve_length": 180.0}


def run_episode(env, seed, on_step=None):
    obs, info = env.reset(seed=seed)
    infos = [info]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(pd_action(obs, GAINS))
        infos.append(info)
        done = terminated or truncated
        if on_step is not None:
            on_step(env.unwrapped, obs, info)
    return infos


@pytest.mark.parametrize("config", [LEFT, RIGHT], ids=["left", "right"])
def test_scripted_pd_changes_lanes_on_the_curve(config):
    env = gym.make("LaneChange-v0", config=config)
    crashed = []

    def no_collision(u, obs, info):
        crashed.extend(v for v in u.road.vehicles if v.crashed)

    results = []
    for seed in range(20):
        infos = run_episode(env, seed, no_collision)
        last = infos[-1]
        results.append(last["is_success"])
        if last["is_success"] and last["commanded"]:
            # One lane over, measured from the start-lane centre across the curve (not in world y).
            assert abs(infos[-1]["ego_lateral"] - infos[-1]["command"] * LANE_WIDTH) < 0.3, (seed, last)
            assert last["completion_time"] > 0
    assert np.mean(results) >= 0.9, results
    assert not crashed, "a collision on the curved road"


def test_curvature_feature_and_control_error_on_the_curve():
    env = gym.make("LaneChange-v0", config={**LEFT, "command_direction": "left"})
    index = [name for name, _, _ in LaneChangeEnv.FEATURES].index("curvature")
    seen = {"straight": [], "curve": [], "keeping": []}

    def record(u, obs, info):
        lane = u.vehicle.lane
        curvature = float(obs["observation"][index]) * 0.01
        if isinstance(lane, CircularLane):
            seen["curve"].append((curvature, 1.0 / lane.radius, u.vehicle.heading))
            if info["command"] == 0:  # lane keeping on the curve, before the command
                seen["keeping"].append(np.abs(obs["control_error"]))
        else:
            seen["straight"].append((curvature, info["ego_x"]))

    infos = run_episode(env, 0, record)
    assert infos[-1]["is_success"]
    assert seen["curve"] and seen["straight"]
    assert all(c == 0.0 for c, _ in seen["straight"])
    assert {round(x) for _, x in seen["straight"]} & set(range(10, 90))  # the straight part before the curve
    for curvature, lane_curvature, _ in seen["curve"]:
        assert curvature == pytest.approx(lane_curvature, rel=1e-6)  # a left curve: positive, 1/R of the ego's lane
    assert {round(1 / c) for c, _, _ in seen["curve"]} >= {196, 200}  # the start lane (R = 200 m), then the inner one
    # The errors are relative to the lane: while the world heading turns (left: negative), the PD keeps them small.
    assert min(h for _, _, h in seen["curve"]) < -0.5
    # Entering the curve (a step in curvature) costs the PD < 0.1 m and < 0.2 m/s (< 0.01 rad); in world coordinates
    # the lateral drift over those 25 steps would be metres.
    keeping = np.array(seen["keeping"])
    assert len(keeping) > 10 and keeping[:, 0].max() < 0.25 and keeping[:, 1].max() < 0.5


def test_control_error_is_zero_when_following_a_curved_lane_centre():
    """An ego exactly on the start-lane centre, heading along the lane, turning with it: no error, no error rate."""
    env = gym.make("LaneChange-v0", config=LEFT)
    env.reset(seed=0)
    u = env.unwrapped
    lane = u.road.network.get_lane(("b", "c", u.start_lane))
    ego = u.vehicle
    ego.position = lane.position(50.0, 0.0)
    ego.heading = lane.heading_at(50.0)
    ego.lane_index, ego.lane = ("b", "c", u.start_lane), lane
    ego.action["steering"] = 0.0
    ego.yaw_rate = -ego.speed / lane.radius  # a left curve: the heading decreases
    error, rate = u.control_error()
    assert error == pytest.approx([0.0, 0.0], abs=1e-9)
    assert rate == pytest.approx([0.0, 0.0], abs=1e-9)
    assert u._road_position(ego) == pytest.approx((100.0 + 50.0, u.start_lateral_y))


def test_traffic_sees_its_leaders_across_the_straight_curve_boundaries():
    """Dense traffic: every vehicle's leader is the nearest vehicle ahead in its lane, wherever the two are."""
    env = gym.make("LaneChange-v0", config={**RIGHT, "departure_interval": [2.0, 3.0]})
    checks = {"across": 0, "total": 0, "steps": 0}
    crashed = []

    def check_leaders(u, obs, info):
        crashed.extend(v for v in u.road.vehicles if v.crashed)
        checks["steps"] += 1
        if checks["steps"] % 3:
            return
        road_position = {id(v): u._road_position(v) for v in u.road.vehicles}
        for v in u.road.vehicles:
            if not isinstance(v, TrafficVehicle):
                continue
            x, _ = road_position[id(v)]
            centre = u.lane_center_y(v.lane_index[2])
            ahead = [(road_position[id(o)][0], i, o) for i, o in enumerate(u.road.vehicles)
                     if o is not v and abs(road_position[id(o)][1] - centre) <= LANE_WIDTH / 2 + 1.0
                     and road_position[id(o)][0] >= x]  # fmt: skip
            expected = min(ahead, key=lambda a: (a[0], a[1]))[2] if ahead else None
            front, _ = u.road.neighbour_vehicles(v, v.lane_index)
            assert front is expected
            checks["total"] += 1
            checks["across"] += front is not None and front.lane_index[:2] != v.lane_index[:2]

    for seed in range(3):
        run_episode(env, seed, check_leaders)
    assert checks["across"] > 20, checks  # leaders on the next segment (straight → curve → straight) were seen
    assert not crashed


def test_straight_road_is_unchanged_by_the_curve_keys():
    """curve_radius None (the default) or 0: the straight segment of LaneChange-v0, the same episode to the bit."""

    def episode(config):
        env = gym.make("LaneChange-v0", config=config)
        out = []
        obs, _ = env.reset(seed=5)
        assert all(type(lane) is StraightLane for lane in env.unwrapped.road.network.lanes_list())
        assert not env.unwrapped.road.chains
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(pd_action(obs, GAINS))
            out.append((obs["observation"].tobytes(), obs["control_error"].tobytes(), reward, info["ego_x"]))
            done = terminated or truncated
        return out

    default = episode(None)
    assert episode({"curve_radius": 0.0}) == default
    assert episode({"curve_radius": None, "curve_start": 50.0, "curve_direction": "right"}) == default


@pytest.mark.parametrize(
    "config, key",
    [
        ({"curve_radius": 50.0}, "curve_radius"),
        ({"curve_radius": -200.0}, "curve_radius"),
        ({"curve_radius": "tight"}, "curve_radius"),
        ({"curve_radius": 200.0, "curve_direction": "up"}, "curve_direction"),
        ({"curve_radius": 200.0, "curve_start": 5.0}, "curve_start"),
        ({"curve_radius": 200.0, "curve_start": 30.0, "ego_start": 50.0}, "curve_start"),
        ({"curve_radius": 200.0, "curve_start": 200.0, "curve_length": 150.0}, "curve_length"),
        ({"curve_radius": 200.0, "curve_length": 400.0, "road_length": 1000.0}, "curve_length"),
        ({"curve_radius": 200.0, "curve_length": 0.0}, "curve_length"),
    ],
)
def test_bad_curve_configs_raise(config, key):
    with pytest.raises(ValueError, match=key):
        gym.make("LaneChange-v0", config=config)
