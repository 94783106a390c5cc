!!python/object/apply:collections.OrderedDict
- - - buffer_size
    - 100000
  - - expert_data
    - sb3_raif/fetch-push-expert-v0
  - - learning_starts
    - 1024
  - - monitor_kwargs
    - info_keywords: !!python/tuple
      - is_success
      - episode_success
      override_existing: true
  - - n_timesteps
    - 1000000.0
  - - policy
    - MultiCamPolicy
  - - preset
    - tiny
  - - train_ratio
    - 64
