# rl-zoo3 hyperparameters for PPO on SliderDock-v0: the configuration of train.py's shipped models.
#
#   python -m rl_zoo3.train --algo ppo --env SliderDock-v0 --gym-packages slider_gym \
#       --conf-file hyperparams/ppo.yml
#
# env_wrapper is applied in list order, innermost first (rl-zoo3's Monitor sits below all of them, on the
# plant): the shield projects every 10 ms period, RepeatAction holds the policy's action for 10 periods
# (the policy acts at 10 Hz), RescaleAction maps the network's [-1, 1]^3 onto U. See the README,
# "rl-zoo3 and plain Stable-Baselines3".
SliderDock-v0:
  env_wrapper:
    - shields.ShieldWrapper
    - gymnasium.wrappers.RepeatAction:
        num_repeats: 10
    - gymnasium.wrappers.RescaleAction:
        min_action: -1.0
        max_action: 1.0
  normalize: "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.995}"
  n_envs: 8
  n_timesteps: !!float 6e5
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  learning_rate: !!float 3e-4
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-0.5)"
