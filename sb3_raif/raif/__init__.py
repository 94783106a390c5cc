"""The RAIF algorithm (world model, imagination actor-critic, the R-AIF parts) and its baseline."""

from sb3_raif.raif.dreamer import Dreamer
from sb3_raif.raif.policies import CnnPolicy, MlpPolicy, MultiCamPolicy, RAIFPolicy
from sb3_raif.raif.raif import RAIF

__all__ = ["RAIF", "CnnPolicy", "Dreamer", "MlpPolicy", "MultiCamPolicy", "RAIFPolicy"]
