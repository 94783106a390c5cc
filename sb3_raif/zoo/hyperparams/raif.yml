# R-AIF (RAIF) on every pixel id, rl-zoo3 format (python -m sb3_raif.zoo train --algo raif).
# Per suite, the paper's settings (the authors' configs.yaml): the preset (network sizes, and the batch x
# sequence length and imagination horizon it holds), train ratio 64, replay 5e5 rows, the paper's budget
# (1M / 3M / 5M env steps); seed data from the suite's expert (made on first use, or:
# python -m sb3_raif.experts seed).
# One env instead of the authors' 4 (a 2-core CPU). Override with -n and -params key:value; a preset's
# constants with -params "preset_kwargs:dict(kl_dyn=0.4)" (or a preset_kwargs: mapping in a block).

# Pixel mountain car: the tiny preset (H 8; the authors' gym_mtc block) with two departures that make a
# seed's outcome far less of a draw at make demo's budget (docs/notes/robustness.md): 8 sequences of 64
# steps per update instead of the preset's 16 (twice the updates, each row replayed as often), and the
# training episodes played on the posterior's mode. The authors' settings: -params batch_size:16
# "policy_kwargs:dict(acting_latent='sample')".
sb3_raif/PixelMountainCar-v0: &mountain_car
  policy: 'MultiCamPolicy'
  n_timesteps: !!float 1e6
  preset: 'tiny'
  batch_size: 8
  policy_kwargs: "dict(acting_latent='mode')"
  buffer_size: 500000
  train_ratio: 64
  learning_starts: 1024
  monitor_kwargs: "dict(info_keywords=('is_success', 'episode_success'))"
  expert_data: 'sb3_raif/mountain-car-expert-v0'

# Meta-World (3 cameras): the medium preset (6 x 20 batches, H 4; the authors' metaworld block).
# A 5e5-row buffer of 3 cameras needs 18 GB, and M+ (the same size, as the authors') as much again once
# it fills: add -params "replay_buffer_kwargs:dict(storage='disk')"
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

# robosuite (4 cameras): the medium preset (6 x 20 batches, H 4; the authors' robosuite block).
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
