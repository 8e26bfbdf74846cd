"""The left/right mirror image of a task's observations and actions, for envs whose road is symmetric.

Mirroring the world about the start-lane centre maps a lane change to the left onto one to the right: lateral
quantities change sign, "left" and "right" entries swap, the rest stays. A transition (s, a, r, s') of such a task
mirrored, (M s, M a, r, M s'), is a transition of the same task, which ``QuadQ(mirror_augmentation=True)`` replays
too (``sb3_quadq.quadq.mirror``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mirror:
    """
    The mirror image of a Dict observation and of an action: ``mirrored[key][i] = signs[key][i] * obs[key][sources[key][i]]``.

    :param sources: per observation key, the index each entry is read from (a permutation that is its own inverse)
    :param signs: per observation key, ±1 per entry
    :param action_signs: ±1 per action entry (in the normalised action box, which must be symmetric on the flipped axes)
    """

    sources: dict[str, np.ndarray]
    signs: dict[str, np.ndarray]
    action_signs: np.ndarray

    def __post_init__(self) -> None:
        for key, source in self.sources.items():
            if not np.array_equal(source[source], np.arange(len(source))):
                raise ValueError(f"Mirror sources of {key!r} must be a permutation that is its own inverse, got {source}")
            if self.signs[key].shape != source.shape or not np.all(np.abs(self.signs[key]) == 1):
                raise ValueError(f"Mirror signs of {key!r} must be ±1 for each of its {len(source)} entries")
            if not np.array_equal(self.signs[key][source], self.signs[key]):
                raise ValueError(f"Mirror signs of {key!r} must agree on swapped entries")

    def observation(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The mirror image of one observation (or a batch: the entries on the last axis)."""
        return {key: self.signs[key] * np.asarray(value)[..., self.sources[key]] for key, value in obs.items()}

    def action(self, action: np.ndarray) -> np.ndarray:
        return self.action_signs * np.asarray(action)


def named_mirror(names: list[str] | tuple[str, ...], negated: set[str]) -> tuple[np.ndarray, np.ndarray]:
    """Sources and signs for named entries: an entry whose name has ``left`` swaps with the one named with ``right``
    instead (and back), an entry in ``negated`` changes sign.

    :param names: the entries' names, in order
    :param negated: names of the entries that change sign
    """
    index = {name: i for i, name in enumerate(names)}
    unknown = negated - set(index)
    if unknown:
        raise ValueError(f"Mirror: no entries named {sorted(unknown)}")
    swap = {"left": "right", "right": "left"}
    sources = []
    for name in names:
        parts = name.split("_")
        partner = "_".join(swap.get(part, part) for part in parts)
        if partner not in index:
            raise ValueError(f"Mirror: {name!r} has no partner {partner!r}")
        sources.append(index[partner])
    signs = np.array([-1.0 if name in negated else 1.0 for name in names], dtype=np.float32)
    return np.array(sources), signs


def signs_negating(size: int, negated: tuple[int, ...]) -> np.ndarray:
    """±1 for ``size`` entries, −1 at the indices in ``negated``."""
    return np.array([-1.0 if i in negated else 1.0 for i in range(size)], dtype=np.float32)
