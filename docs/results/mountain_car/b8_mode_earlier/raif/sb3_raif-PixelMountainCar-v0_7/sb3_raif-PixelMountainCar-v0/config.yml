!!python/object/apply:collections.OrderedDict
- - - batch_size
    - 8
  - - buffer_size
    - 500000
  - - expert_data
    - sb3_raif/mountain-car-expert-v0
  - - learning_starts
    - 1024
  - - monitor_kwargs
    - info_keywords: !!python/tuple
      - is_success
      - episode_success
      override_existing: false
  - - n_timesteps
    - 1000000.0
  - - policy
    - MultiCamPolicy
  - - policy_kwargs
    - dict(acting_latent='mode')
  - - preset
    - tiny
  - - preset_kwargs
    - crspp_initial: own
      ig_mean_act: identity
      ig_transition: entering
      state_entropy_weighted: true
  - - replay_buffer_kwargs
    - positive_buffer_size: 125000
  - - train_ratio
    - 64
