"""lsts-jax: logic-guided curriculum RL (LSTS) in pure JAX.

Data flows one way: spec text -> SpecGraph arrays -> (teacher, learner, env) inside one jitted loop ->
results on the host. See README.md for the overview.
"""

__version__ = "0.1.0"
