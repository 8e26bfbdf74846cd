from sb3_quadq.quadq.policies import (
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    QuadQPolicy,
    UnsupportedActionSpaceError,
    pid_action,
)
from sb3_quadq.quadq.quadq import NonFiniteTrainingError, QuadQ

__all__ = [
    "CnnPolicy",
    "MlpPolicy",
    "MultiInputPolicy",
    "NonFiniteTrainingError",
    "QuadQ",
    "QuadQPolicy",
    "UnsupportedActionSpaceError",
    "pid_action",
]
