from sb3_dsac.dsac.dsac import DSAC, UpdateStatistics
from sb3_dsac.dsac.policies import CnnPolicy, DSACPolicy, GaussianCritic, MlpPolicy, MultiInputPolicy

__all__ = ["DSAC", "CnnPolicy", "DSACPolicy", "GaussianCritic", "MlpPolicy", "MultiInputPolicy", "UpdateStatistics"]
