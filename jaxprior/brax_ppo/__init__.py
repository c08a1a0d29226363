"""The core PPO on Brax environments (``jaxprior ppo ...``)."""
