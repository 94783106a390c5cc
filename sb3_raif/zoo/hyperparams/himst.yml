# Himst-G (sb3_raif.HimstAIF: DAIVPG's agent with precision 12 and the squared-error epistemic term) on every pixel id,
# with the same world model, sizes, batches, train ratio, replay and seed data as raif.yml and dreamer.yml,
# so that the comparison isolates the objective (python -m sb3_raif.zoo train --algo himst).
# No imagination: imagination_horizon is not used. One env instead of the authors' 4 (a 2-core CPU).
# Override with -n and -params key:value (efe_precision, epistemic, epistemic_scale; docs/daivpg.md).

# Pixel mountain car: the tiny preset (16 x 64 batches; the authors' gym_mtc block).
sb3_raif/PixelMountainCar-v0: &mountain_car
  policy: 'MultiCamPolicy'
  n_timesteps: !!float 1e6
  preset: 'tiny'
  buffer_size: 500000
  train_ratio: 64
  learning_starts: 1024
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
  expert_data: 'sb3_raif/mountain-car-expert-v0'

# Meta-World (3 cameras): the medium preset (6 x 20 batches; the authors' metaworld block).
# A 5e5-row buffer of 3 cameras needs 18 GB: add -params "replay_buffer_kwargs:dict(storage='disk')"
# (or a smaller buffer_size) on a smaller machine.
sb3_raif/MetaWorld-button-press-v0: &metaworld
  policy: 'MultiCamPolicy'
  n_timesteps: !!float 3e6
  preset: 'medium'
  buffer_size: 500000
  train_ratio: 64
  learning_starts: 1024
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
  expert_data: 'sb3_raif/metaworld-button-press-expert-v0'
sb3_raif/MetaWorld-drawer-close-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-drawer-close-expert-v0'
sb3_raif/MetaWorld-window-open-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-window-open-expert-v0'
sb3_raif/MetaWorld-handle-pull-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-handle-pull-expert-v0'
sb3_raif/MetaWorld-door-close-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-door-close-expert-v0'
sb3_raif/MetaWorld-door-open-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-door-open-expert-v0'
sb3_raif/MetaWorld-reach-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-reach-expert-v0'
sb3_raif/MetaWorld-pick-place-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-pick-place-expert-v0'
sb3_raif/MetaWorld-push-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-push-expert-v0'
sb3_raif/MetaWorld-soccer-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-soccer-expert-v0'
sb3_raif/MetaWorld-plate-slide-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-plate-slide-expert-v0'
sb3_raif/MetaWorld-disassemble-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-disassemble-expert-v0'
sb3_raif/MetaWorld-lever-pull-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-lever-pull-expert-v0'
# Beyond Table 2: Figure 3's second panel (the button behind a wall).
sb3_raif/MetaWorld-button-press-wall-v0:
  <<: *metaworld
  expert_data: 'sb3_raif/metaworld-button-press-wall-expert-v0'

# robosuite (4 cameras): the medium preset (6 x 20 batches; the authors' robosuite block).
sb3_raif/Robosuite-Door-v0: &robosuite
  policy: 'MultiCamPolicy'
  n_timesteps: !!float 5e6
  preset: 'medium'
  buffer_size: 500000
  train_ratio: 64
  learning_starts: 1024
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
  expert_data: 'sb3_raif/robosuite-door-expert-v0'
sb3_raif/Robosuite-Lift-v0:
  <<: *robosuite
  expert_data: 'sb3_raif/robosuite-lift-expert-v0'

# Fetch (beyond the paper): Meta-World's settings; seed data from the scripted experts (envs/fetch.py).
sb3_raif/Fetch-Reach-v0: &fetch
  policy: 'MultiCamPolicy'
  n_timesteps: !!float 1e6
  preset: 'medium'
  buffer_size: 500000
  train_ratio: 64
  learning_starts: 1024
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
  expert_data: 'sb3_raif/fetch-reach-expert-v0'
sb3_raif/Fetch-Push-v0:
  <<: *fetch
  expert_data: 'sb3_raif/fetch-push-expert-v0'
