from sb3_quadq.quadq.policies import MlpPolicy, MultiInputPolicy, QuadQPolicy
from sb3_quadq.quadq.quadq import QuadQ

__all__ = ["MlpPolicy", "MultiInputPolicy", "QuadQ", "QuadQPolicy"]
