!!python/object/apply:collections.OrderedDict
- - - buffer_size
    - 100000
  - - expert_data
    - sb3_raif/robosuite-door-expert-v0
  - - learning_starts
    - 1024
  - - monitor_kwargs
    - info_keywords: !!python/tuple
      - is_success
      - episode_success
      override_existing: false
  - - n_timesteps
    - 5000000.0
  - - policy
    - MultiCamPolicy
  - - preset
    - tiny
  - - train_ratio
    - 64
