from sb3_dsac.dsac.dsac import DSAC, UpdateStatistics
from sb3_dsac.dsac.policies import CnnPolicy, DistributionalCritic, DSACPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["DSAC", "CnnPolicy", "DSACPolicy", "DistributionalCritic", "MlpPolicy", "MultiInputPolicy", "UpdateStatistics"]
