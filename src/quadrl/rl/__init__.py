"""Reinforcement learning: the paper's Soft Actor-Critic."""
