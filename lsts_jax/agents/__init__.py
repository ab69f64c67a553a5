"""Learners with a leading edge axis: networks, PPO (gridworlds), DDPG + HER with episode replay (Panda)."""
