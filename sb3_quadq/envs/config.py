"""The env ``config`` keys, each declared once (type, range and default), and the validation of ``config`` dicts.

highway-env's ``configure`` is a silent shallow ``dict.update``; ours checks every key against a schema and
merges nested dicts (``reward_weights``, ``driver_shares``) key by key, so a partial dict keeps the defaults.
An env's ``default_config()`` is :func:`schema_defaults` of its schema, so a key's default sits next to its range.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from numbers import Real
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Key:
    """Schema of one config key.

    :param kind: ``"int"``, ``"float"``, ``"bool"``, ``"choice"``, ``"interval"`` (``[min, max]``, min ≤ max),
        ``"pair"`` (two numbers), ``"dict"`` (nested schema in ``keys``), ``"bool_or_none"`` or ``"float_or_none"``
        (a number in range, or ``None`` for "off")
    :param low: smallest allowed value (numbers and interval ends)
    :param high: largest allowed value
    :param choices: allowed values of a ``"choice"``
    :param keys: nested schema of a ``"dict"``
    :param default: the value in ``default_config()`` (a ``"dict"``'s is made of its ``keys``' defaults)
    """

    kind: str
    low: float | None = None
    high: float | None = None
    choices: tuple | None = None
    keys: dict[str, Key] | None = None
    default: Any = None

    def default_value(self) -> Any:
        """A fresh copy of the default (configs must not share the lists and dicts of the schema)."""
        if self.kind == "dict":
            return {name: key.default_value() for name, key in self.keys.items()}
        return copy.deepcopy(self.default)

    def describe(self) -> str:
        if self.kind == "choice":
            return f"one of {list(self.choices)}"
        if self.kind == "dict":
            return f"a dict with keys among {sorted(self.keys)}"
        if self.kind in ("bool", "bool_or_none"):
            return "True or False" + (" or None" if self.kind == "bool_or_none" else "")
        if self.kind == "pair":
            return "a pair of numbers [x, y]"
        bounds = f"in [{self.low}, {self.high}]"
        if self.kind == "float_or_none":
            return f"a number {bounds} or None"
        if self.kind == "interval":
            return f"[min, max] with min <= max, both {bounds}"
        return f"{'an integer' if self.kind == 'int' else 'a number'} {bounds}"


def _is_number(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def _check_value(name: str, key: Key, value: Any) -> None:  # noqa: C901  (one branch per schema kind)
    def fail() -> None:
        raise ValueError(f"Invalid config value for {name!r}: {value!r}; allowed: {key.describe()}")

    def in_range(x: Any) -> bool:
        return _is_number(x) and (key.low is None or x >= key.low) and (key.high is None or x <= key.high)

    if key.kind == "bool":
        if not isinstance(value, bool):
            fail()
    elif key.kind == "bool_or_none":
        if value is not None and not isinstance(value, bool):
            fail()
    elif key.kind == "choice":
        if value not in key.choices:
            fail()
    elif key.kind == "int":
        if not (isinstance(value, int | np.integer) and not isinstance(value, bool) and in_range(value)):
            fail()
    elif key.kind == "float":
        if not in_range(value):
            fail()
    elif key.kind == "float_or_none":
        if value is not None and not in_range(value):
            fail()
    elif key.kind in ("interval", "pair"):
        if not (isinstance(value, (list, tuple)) and len(value) == 2 and all(_is_number(v) for v in value)):
            fail()
        if key.kind == "interval" and not (in_range(value[0]) and in_range(value[1]) and value[0] <= value[1]):
            fail()
    elif key.kind == "dict":
        if not isinstance(value, dict):
            fail()
        for sub_name, sub_value in value.items():
            if sub_name not in key.keys:
                raise ValueError(f"Unknown config key {name}[{sub_name!r}]; allowed keys: {sorted(key.keys)}")
            _check_value(f"{name}[{sub_name!r}]", key.keys[sub_name], sub_value)
    else:  # pragma: no cover - schema error
        raise TypeError(f"Unknown schema kind {key.kind}")


def merge_config(current: dict, update: dict | None, schema: dict[str, Key]) -> dict:
    """Validate ``update`` against ``schema`` and merge it into a copy of ``current``.

    :param current: the current (valid) config
    :param update: the keys to change (``None``: nothing)
    :param schema: the allowed keys
    :return: the merged config
    :raises ValueError: naming the offending key and its allowed values
    """
    merged = dict(current)
    if not update:
        return merged
    if not isinstance(update, dict):
        raise ValueError(f"config must be a dict, got {type(update).__name__}")
    for name, value in update.items():
        if name not in schema:
            raise ValueError(f"Unknown config key {name!r}; allowed keys: {sorted(schema)}")
        key = schema[name]
        _check_value(name, key, value)
        if key.kind == "dict":
            merged[name] = {**current.get(name, {}), **value}
        elif key.kind in ("interval", "pair"):
            merged[name] = [float(value[0]), float(value[1])]
        elif key.kind == "int":
            merged[name] = int(value)  # np.int64 too
        else:
            merged[name] = value
    return merged


def schema_defaults(schema: dict[str, Key]) -> dict:
    """The config of every key's default, in the schema's order.

    :param schema: the allowed keys
    :return: a new dict (its lists and dicts are copies)
    """
    return {name: key.default_value() for name, key in schema.items()}


#: Keys that highway-env's ``AbstractEnv`` and its viewer read (the only highway-env keys the envs have; the
#: observation and action types are the tasks' own, and traffic is ``traffic.py``'s).
BASE_SCHEMA = {
    "simulation_frequency": Key("int", 1, 100, default=10),  # [Hz]; one simulation frame per agent step
    "policy_frequency": Key("int", 1, 100, default=10),  # [Hz]
    "screen_width": Key("int", 16, 4096, default=800),
    "screen_height": Key("int", 16, 4096, default=200),
    "centering_position": Key("pair", default=[0.3, 0.5]),
    "scaling": Key("float", 0.1, 100.0, default=4.0),
    "show_trajectories": Key("bool", default=False),
    "render_agent": Key("bool", default=True),
    "offscreen_rendering": Key("bool_or_none", default=None),
    "manual_control": Key("choice", choices=(False,), default=False),
    "real_time_rendering": Key("bool", default=False),
    # FastRoad always searches along lane lines
    "neighbour_vehicles_connected_lanes": Key("choice", choices=(True,), default=True),
}

#: Keys of the surrounding traffic (paper §5.1), shared by both tasks.
TRAFFIC_SCHEMA = {
    "departure_interval": Key("interval", 0.5, 120.0, default=[5.0, 10.0]),  # [s] per lane (paper §5.1)
    "initial_speed_kmh": Key("interval", 0.0, 144.0, default=[30.0, 50.0]),  # [km/h] (paper §5.1)
    # [km/h] IDM desired speed / speed limit (paper §5.1)
    "desired_speed_kmh": Key("interval", 1.0, 144.0, default=[80.0, 120.0]),
    "driver_shares": Key(
        "dict", keys={"aggressive": Key("float", 0.0, 1.0, default=0.1), "defensive": Key("float", 0.0, 1.0, default=0.1)}
    ),
}


def weights_key(defaults: dict[str, float]) -> Key:
    """Schema of ``reward_weights``: the task's weight names, each a number >= 0, with ``defaults`` as defaults."""
    return Key("dict", keys={name: Key("float", 0.0, 1e6, default=value) for name, value in defaults.items()})


def check_acceleration_range(config: dict) -> None:
    """``acceleration_range`` must hold zero strictly inside: the ego has to be able to brake and to speed up.

    :raises ValueError: naming the key
    """
    low, high = config["acceleration_range"]
    if not low < 0.0 < high:
        raise ValueError(
            f"Invalid config value for 'acceleration_range': {[low, high]}; allowed: [low, high] with low < 0 < high"
        )


def check_cross_keys(config: dict) -> None:
    """Constraints between keys of the shared schema.

    :raises ValueError: naming the keys
    """
    if config["simulation_frequency"] % config["policy_frequency"] != 0:
        raise ValueError(
            "Invalid config: 'simulation_frequency' must be a multiple of 'policy_frequency', "
            f"got {config['simulation_frequency']} and {config['policy_frequency']}"
        )
    shares = config["driver_shares"]
    if shares["aggressive"] + shares["defensive"] > 1.0:
        raise ValueError(f"Invalid config value for 'driver_shares': {shares}; allowed: shares summing to at most 1")
