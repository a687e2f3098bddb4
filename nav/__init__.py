"""UAV navigation: grid world, sensors, fusion, rewards and agents (MF-MRL).

Importing ``nav`` registers the gymnasium environments (entry point :class:`nav.env.UAVGridEnv`,
loaded only when an environment is made):

- ``nav/UAVGrid-v0``: the bundled static map;
- ``nav/UAVGridDynamic-v0``: the same map with the paper's four dynamic obstacles (Table 7);
- ``nav/UAVGridCrossing-v0``: the same map with three movers that cross its static optimum when
  a drone flying it passes (:class:`nav.world.CrossingMovers` defaults, seed 0);
- ``nav/UAVGridCrossingRandom-v0``: crossing movers drawn afresh each episode from the env's
  seeded generator, each with a phase jittered by up to :data:`RANDOM_PHASE_JITTER` steps
  (for training policies that react to movers rather than memorise one schedule).

>>> import gymnasium as gym
>>> import nav
>>> env = gym.make("nav/UAVGrid-v0", sensing="single")
>>> obs, info = env.reset(seed=0)
>>> obs.shape, info["pose"]
((331,), (0, 31, 2))
"""

from typing import Any

import gymnasium

#: The registered environment ids.
ENV_IDS = (
    "nav/UAVGrid-v0",
    "nav/UAVGridDynamic-v0",
    "nav/UAVGridCrossing-v0",
    "nav/UAVGridCrossingRandom-v0",
)
#: Default episode length cap [steps]: the paper's Table 4 reports 128.00 steps as the average
#: path length of a configuration that never reached the goal, i.e. its episodes were cut at 128.
DEFAULT_MAX_EPISODE_STEPS = 128
#: Phase jitter of the random crossing movers [steps] (ours: a mover may be in the path's cell
#: up to 3 steps before or after the drone flying the static optimum).
RANDOM_PHASE_JITTER = 3


def _register() -> None:
    # Movers as CrossingMovers' keyword arguments: importing nav imports no submodule.
    kwargs: tuple[dict[str, Any], ...] = (
        {"dynamic": False},
        {"dynamic": True},
        {"movers": {}},
        {"movers": {"phase_jitter": RANDOM_PHASE_JITTER, "redraw": True}},
    )
    for env_id, extra in zip(ENV_IDS, kwargs, strict=True):
        if env_id not in gymnasium.registry:
            # The TimeLimit wrapper alone truncates a made env (nav.env.UAVGridEnv's doc).
            gymnasium.register(
                id=env_id,
                entry_point="nav.env:UAVGridEnv",
                kwargs={**extra, "max_episode_steps": None},
                max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
            )


_register()
