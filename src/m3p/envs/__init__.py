"""Gymnasium environments (``pip install 'm3p[gym]'``). Importing this module registers
``m3p/ActiveLocalization-v0``::

    import gymnasium, m3p.envs
    env = gymnasium.make("m3p/ActiveLocalization-v0", world="maze", max_time=300)
"""

from gymnasium.envs.registration import register

from .active_localization import ActiveLocalizationEnv, M3PExpert, M3PObservationPolicy, belief_from_observation

register(id="m3p/ActiveLocalization-v0", entry_point="m3p.envs.active_localization:ActiveLocalizationEnv")

__all__ = ["ActiveLocalizationEnv", "M3PExpert", "M3PObservationPolicy", "belief_from_observation"]
