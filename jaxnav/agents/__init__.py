"""Agents: networks, the Beta policy and Safe PPO (PPO-Lagrangian)."""
