"""sb3-quadq: the Quadratic Q-network for Stable-Baselines3, and the paper's driving tasks.

Importing the package registers the gymnasium environments ``LaneChange-v0`` and ``RampMerge-v1`` (and
``RampMerge-v0``, its first version).
"""

from importlib.metadata import PackageNotFoundError, version

from sb3_quadq import envs  # noqa: F401  (registers the environments)
from sb3_quadq.quadq import QuadQ, QuadQPolicy

try:
    __version__ = version("sb3-quadq")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0"

__all__ = ["QuadQ", "QuadQPolicy", "__version__"]
