"""Pure model layer: dynamics, observation, cost, noise and belief filter of each scenario (no Gymnasium).

Functions take an array namespace ``xp`` where the envs step them with NumPy (``jax.numpy`` by default), so
the same definition serves the env, the filters and the jit-compiled planners. One module per scenario, imported
by name (the package exports none of them):

- ``pedestrian_crossing``: the robot and the pedestrian at a crossing (thesis chapter 5);
- ``target_tracking``: range-only tracking of Brownian targets (3.4.1);
- ``manipulation``: pushing a plate of unknown mass, inertia, arm and friction (3.4.2);
- ``crowd_navigation`` (with ``crowd_synthetic``, its social-force crowd): navigation among pedestrians (chapter 4);
- ``motion_communication``: motion-based communication with a monocular camera (chapter 2);
- ``highway``: the ego vehicle of the highway-env adapters (kinematic bicycle) and their costs.
"""
