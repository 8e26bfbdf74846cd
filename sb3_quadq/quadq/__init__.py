from sb3_quadq.quadq.policies import MlpPolicy, MultiInputPolicy, QuadQPolicy, pid_action
from sb3_quadq.quadq.quadq import NonFiniteTrainingError, QuadQ

__all__ = ["MlpPolicy", "MultiInputPolicy", "NonFiniteTrainingError", "QuadQ", "QuadQPolicy", "pid_action"]
