"""The RAIF algorithm: world model, imagination actor-critic and (next) the R-AIF parts."""

from sb3_raif.raif.policies import CnnPolicy, MlpPolicy, MultiCamPolicy, RAIFPolicy
from sb3_raif.raif.raif import RAIF

__all__ = ["RAIF", "CnnPolicy", "MlpPolicy", "MultiCamPolicy", "RAIFPolicy"]
