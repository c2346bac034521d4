"""sb3_cacc: delay-aware multi-agent RL for CACC platoons on Stable-Baselines3 (DAMARL).

Liu, Wang, Hang, Sun: "Delay-Aware Multi-Agent Reinforcement Learning for Cooperative Adaptive
Cruise Control with Model-based Stability Enhancement".
"""

__version__ = "0.1.0"
