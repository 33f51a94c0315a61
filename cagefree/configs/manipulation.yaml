# Object manipulation with unknown mass properties (thesis §3.4.2). Spec: shared/spec/manipulation.md.
# env: keys of cagefree.models.manipulation.ManipulationParams. Minimal file: the lead adds agents and
# experiments.
env: {}
agents: {}
