"""Gymnasium environments (optional extra ``gym``: ``pip install 'tactile-recovery[gym]'``).

Importing this package registers them::

    import gymnasium
    import tactile_recovery.envs  # noqa: F401  (registers the ids)

    env = gymnasium.make("tactile_recovery/WallImpact-v0")               # one drone
    envs = gymnasium.make_vec("tactile_recovery/WallImpact-v0", num_envs=1024)  # batched

``tactile_recovery/Scenario-v0`` takes any scenario (``scenario="fig6-ellipse"`` or a file).
The contract (observation, action, reward, termination, reset): docs/envs.md.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - the optional extra is missing
    raise ImportError("tactile_recovery.envs needs gymnasium: "
                      "pip install 'tactile-recovery[gym]'") from exc

from .recovery import (
    ACTION_MODES,
    OBS_PARTS,
    RecoveryEnv,
    RecoveryVectorEnv,
    ReflexPolicy,
    RewardWeights,
    action_bounds,
)

__all__ = [
    "ACTION_MODES",
    "ENV_IDS",
    "OBS_PARTS",
    "RecoveryEnv",
    "RecoveryVectorEnv",
    "ReflexPolicy",
    "RewardWeights",
    "action_bounds",
]

#: The registered ids and the scenario each flies by default.
ENV_IDS = {"tactile_recovery/WallImpact-v0": "table2-wall",
           "tactile_recovery/Scenario-v0": "hover"}

for _id, _scenario in ENV_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id, entry_point="tactile_recovery.envs.recovery:RecoveryEnv",
            vector_entry_point="tactile_recovery.envs.recovery:RecoveryVectorEnv",
            kwargs={"scenario": _scenario})
