"""Scripted expert for LIBERO tasks: BDDL goal -> plan -> motion primitives -> OSC_POSE actions.

Public API::

    from vla4d_data.sources.expert import rollout, ExpertResult
    result = rollout(env, seed)  # env: vla4d_data.sim.LiberoSim (render=False is enough)
"""

from .rollout import ExpertResult, rollout

__all__ = ["ExpertResult", "rollout"]
