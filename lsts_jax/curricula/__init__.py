"""Curricula on the shared edge-task / learner machinery.

LSTS (and LSTS^ct) and the baselines DiRL, TSCL, QRM, GSRS and PPO from scratch.
"""
