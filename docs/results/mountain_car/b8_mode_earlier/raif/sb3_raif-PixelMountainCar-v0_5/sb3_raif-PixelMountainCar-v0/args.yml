!!python/object/apply:collections.OrderedDict
- - - algo
    - raif
  - - conf_file
    - /work/main/sb3_raif/zoo/hyperparams/raif.yml
  - - device
    - auto
  - - env
    - sb3_raif/PixelMountainCar-v0
  - - env_kwargs
    - null
  - - eval_env_kwargs
    - null
  - - eval_episodes
    - 5
  - - eval_freq
    - -1
  - - gym_packages
    - - sb3_raif
  - - hyperparams
    - monitor_kwargs:
        info_keywords: !!python/tuple
        - is_success
        - episode_success
        override_existing: false
      preset_kwargs:
        crspp_initial: own
        ig_mean_act: identity
        ig_transition: entering
        state_entropy_weighted: true
      replay_buffer_kwargs:
        positive_buffer_size: 125000
  - - log_folder
    - null
  - - n_eval_envs
    - 1
  - - n_timesteps
    - 12500
  - - save_freq
    - -1
  - - seed
    - 5
  - - trained_agent
    - ''
  - - vec_env
    - dummy
