"""Single-file CleanRL-style CBD-RL scripts: cbd_dqn.py, cbd_ppo_atari.py, cbd_sac_continuous.py."""
