# SAC on the state twins (the experts) and on the pixel ids (the model-free baseline), in rl-zoo3's
# format: one block per env id, else `default`. Read by `python -m sb3_raif.experts train --algo sac`
# and `python -m sb3_raif.zoo train --algo sac` through rl_zoo3's ExperimentManager.
# Measured costs: docs/experts.md.

# Used for any env id without its own block (rl-zoo3's MuJoCo-style SAC).
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  learning_starts: 10000

# rl-zoo3's tuned MountainCarContinuous-v0 settings (gSDE), on the 100-step state twin: 100% success
# at 50k steps (seed 0, 293 s of training here).
sb3_raif/PixelMountainCar-State-v0:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 50000
  batch_size: 512
  ent_coef: 0.1
  train_freq: 32
  gradient_steps: 32
  gamma: 0.9999
  tau: 0.01
  learning_starts: 0
  use_sde: True
  policy_kwargs: "dict(log_std_init=-3.67, net_arch=[64, 64], use_expln=True)"
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"

# robosuite (Panda, OSC_POSE, 500 agent steps at 20 Hz) with robosuite's shaped reward, as in the
# paper's SAC experts. One env; robosuite's state env steps at about 180 steps/s on this CPU and
# SAC with these settings at about 50 steps/s: 300k steps take about 100 min (not trained here).
sb3_raif/Robosuite-Door-State-v0: &robosuite
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  learning_starts: 3300
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[256, 256])"
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
sb3_raif/Robosuite-Lift-State-v0: *robosuite

# Meta-World state twins.
sb3_raif/MetaWorld-button-press-State-v0: &metaworld
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  learning_starts: 5000
  policy_kwargs: "dict(net_arch=[256, 256])"
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
sb3_raif/MetaWorld-drawer-close-State-v0: *metaworld
sb3_raif/MetaWorld-window-open-State-v0: *metaworld
sb3_raif/MetaWorld-handle-pull-State-v0: *metaworld
sb3_raif/MetaWorld-door-close-State-v0: *metaworld
sb3_raif/MetaWorld-door-open-State-v0: *metaworld
sb3_raif/MetaWorld-reach-State-v0: *metaworld
sb3_raif/MetaWorld-pick-place-State-v0: *metaworld
sb3_raif/MetaWorld-push-State-v0: *metaworld
sb3_raif/MetaWorld-soccer-State-v0: *metaworld
sb3_raif/MetaWorld-plate-slide-State-v0: *metaworld
sb3_raif/MetaWorld-disassemble-State-v0: *metaworld
sb3_raif/MetaWorld-lever-pull-State-v0: *metaworld
sb3_raif/MetaWorld-button-press-wall-State-v0: *metaworld

# Fetch state twins (the experts' upper bound; not trained here).
sb3_raif/Fetch-Reach-State-v0: &fetch_state
  <<: *robosuite
  n_timesteps: !!float 2e5
  learning_starts: 1000
sb3_raif/Fetch-Push-State-v0: *fetch_state

# SAC on the pixel ids: the model-free off-policy baseline (SB3's CnnPolicy for mountain car's one
# image, MultiInputPolicy for the camera Dicts). SB3's replay stores each observation twice (obs and
# next_obs): 1e5 rows of one 64x64x3 image are 2.5 GB, of three cameras 7.4 GB.
# Mountain car updates once per 4 env steps (rl-zoo3's Atari ratio for DQN): one update per step
# made a 20k-step run about 2.2 h on 2 cores (docs/results.md has the measured cost).
sb3_raif/PixelMountainCar-v0:
  n_timesteps: !!float 1e6
  policy: 'CnnPolicy'
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 4
  gradient_steps: 1
  ent_coef: 'auto'
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
sb3_raif/MetaWorld-button-press-v0: &metaworld_pixels
  n_timesteps: !!float 3e6
  policy: 'MultiInputPolicy'
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  ent_coef: 'auto'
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
  buffer_size: 50000
sb3_raif/Robosuite-Lift-v0: *robosuite_pixels
sb3_raif/Fetch-Reach-v0: &fetch_pixels
  <<: *metaworld_pixels
  n_timesteps: !!float 1e6
sb3_raif/Fetch-Push-v0: *fetch_pixels
