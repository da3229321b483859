"""The batched racing environment and its parts (see docs/policy.md).

Importing the package registers the Gymnasium id ``mavrace/Racing-v0``
(:class:`policy.env.gym_wrapper.RacingGymEnv`; keyword arguments ``course``, ``params``,
``config``).
"""
import gymnasium

if "mavrace/Racing-v0" not in gymnasium.registry:
    gymnasium.register(id="mavrace/Racing-v0",
                       entry_point="policy.env.gym_wrapper:RacingGymEnv")
