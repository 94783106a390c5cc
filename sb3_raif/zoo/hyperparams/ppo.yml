# PPO on the state twins (the experts) and on the pixel ids (the model-free baseline), in rl-zoo3's
# format: one block per env id, else `default`. Read by `python -m sb3_raif.experts train --algo ppo`
# and `python -m sb3_raif.zoo train --algo ppo` through rl_zoo3's ExperimentManager, so every
# rl-zoo3 key works: n_envs, n_timesteps, policy, normalize, policy_kwargs strings, linear schedules
# ("lin_3e-4"), env_wrapper, callback, monitor_kwargs. Measured costs: docs/experts.md.

# Used for any env id without its own block (rl-zoo3's MuJoCo-style PPO).
default:
  n_envs: 1
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 2048
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.99
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 3e-4
  clip_range: 0.2

# 100 agent steps (action repeat 2), gymnasium's dense MountainCarContinuous reward. rl-zoo3's tuned
# MountainCarContinuous-v0 settings (gSDE, n_steps 8, 20k steps) solve it for some seeds only (42% and
# 100% success for seeds 0 and 1 at 20k steps, 60 s; 98% for seed 0 at 40k, 115 s). Wide Gaussian
# exploration (log_std_init 0.5: actions mostly saturate at +-1, i.e. random pumping) over 4 envs finds
# the flag early; 30k steps gave 100% success for seeds 0-4, about 13 s of training each.
sb3_raif/PixelMountainCar-State-v0:
  n_envs: 4
  n_timesteps: !!float 3e4
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 64
  batch_size: 64
  gamma: 0.999
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  n_epochs: 10
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=0.5)"
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"

# Meta-World v3 state twins: 39-dim state, shaped reward summed over the action repeat of 3,
# 160 agent steps. Goals vary per episode. About 700 steps/s here: 300k steps take about 7.5 min.
# Measured (seed 0, 50 eval episodes): button-press 100% at 300k (99% of training episodes by 52k),
# reach and drawer-close 100% at 100k, door-open 14% at 300k (still improving).
sb3_raif/MetaWorld-button-press-State-v0: &metaworld
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 320
  batch_size: 256
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  n_epochs: 10
  ent_coef: 0.0
  clip_range: 0.2
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-0.5, net_arch=dict(pi=[256, 256], vf=[256, 256]))"
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
sb3_raif/MetaWorld-drawer-close-State-v0:
  <<: *metaworld
  n_timesteps: !!float 1e5
sb3_raif/MetaWorld-window-open-State-v0: *metaworld
sb3_raif/MetaWorld-handle-pull-State-v0: *metaworld
sb3_raif/MetaWorld-door-close-State-v0: *metaworld
sb3_raif/MetaWorld-door-open-State-v0: *metaworld
sb3_raif/MetaWorld-reach-State-v0:
  <<: *metaworld
  n_timesteps: !!float 1e5
sb3_raif/MetaWorld-pick-place-State-v0: *metaworld
sb3_raif/MetaWorld-push-State-v0: *metaworld
sb3_raif/MetaWorld-soccer-State-v0: *metaworld
sb3_raif/MetaWorld-plate-slide-State-v0: *metaworld
sb3_raif/MetaWorld-disassemble-State-v0: *metaworld
sb3_raif/MetaWorld-lever-pull-State-v0: *metaworld
sb3_raif/MetaWorld-button-press-wall-State-v0: *metaworld

# Robosuite and Fetch state twins (the experts' upper bound; not trained here).
sb3_raif/Robosuite-Door-State-v0: &robosuite_state
  n_envs: 4
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 500
  batch_size: 250
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  n_epochs: 10
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[256, 256]))"
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
sb3_raif/Robosuite-Lift-State-v0: *robosuite_state
sb3_raif/Fetch-Reach-State-v0: &fetch_state
  <<: *robosuite_state
  n_steps: 200
  batch_size: 200
sb3_raif/Fetch-Push-State-v0: *fetch_state

# PPO on the pixel ids: the model-free baseline of the comparisons (SB3's CnnPolicy for mountain
# car's one image, MultiInputPolicy for the camera Dicts; Nature-CNN per camera). Sparse rewards:
# no seed data, no reward shaping.
sb3_raif/PixelMountainCar-v0:
  n_envs: 4
  n_timesteps: !!float 1e6
  policy: 'CnnPolicy'
  n_steps: 128
  batch_size: 256
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 2.5e-4
  clip_range: 0.1
  ent_coef: 0.01
  vf_coef: 0.5
  policy_kwargs: "dict(log_std_init=0.5)"
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
sb3_raif/MetaWorld-button-press-v0: &metaworld_pixels
  n_envs: 4
  n_timesteps: !!float 3e6
  policy: 'MultiInputPolicy'
  n_steps: 160
  batch_size: 160
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 2.5e-4
  clip_range: 0.1
  ent_coef: 0.01
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
sb3_raif/MetaWorld-drawer-close-v0: *metaworld_pixels
sb3_raif/MetaWorld-window-open-v0: *metaworld_pixels
sb3_raif/MetaWorld-handle-pull-v0: *metaworld_pixels
sb3_raif/MetaWorld-door-close-v0: *metaworld_pixels
sb3_raif/MetaWorld-door-open-v0: *metaworld_pixels
sb3_raif/MetaWorld-reach-v0: *metaworld_pixels
sb3_raif/MetaWorld-pick-place-v0: *metaworld_pixels
sb3_raif/MetaWorld-push-v0: *metaworld_pixels
sb3_raif/MetaWorld-soccer-v0: *metaworld_pixels
sb3_raif/MetaWorld-plate-slide-v0: *metaworld_pixels
sb3_raif/MetaWorld-disassemble-v0: *metaworld_pixels
sb3_raif/MetaWorld-lever-pull-v0: *metaworld_pixels
sb3_raif/MetaWorld-button-press-wall-v0: *metaworld_pixels
sb3_raif/Robosuite-Door-v0: &robosuite_pixels
  <<: *metaworld_pixels
  n_timesteps: !!float 5e6
  n_steps: 500
  batch_size: 250
sb3_raif/Robosuite-Lift-v0: *robosuite_pixels
sb3_raif/Fetch-Reach-v0: &fetch_pixels
  <<: *metaworld_pixels
  n_timesteps: !!float 1e6
  n_steps: 200
  batch_size: 200
sb3_raif/Fetch-Push-v0: *fetch_pixels
