"""Gymnasium environments: thin shells over ``cagefree.models``, one module per scenario, imported by name (the
package exports none of them; ``gym.make`` with the ids of ``cagefree.ENV_IDS`` is the usual way in):
``pedestrian_crossing``, ``target_tracking``, ``manipulation``, ``crowd_navigation``, ``motion_communication``,
``highway``. ``_base`` holds the shared ``CagefreeEnv``, ``rendering`` the top-down renderer.
"""
