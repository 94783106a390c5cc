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
        override_existing: true
      preset_kwargs:
        decoder_stride: 4
  - - log_folder
    - null
  - - n_eval_envs
    - 1
  - - n_timesteps
    - 12500
  - - save_freq
    - -1
  - - seed
    - 1
  - - trained_agent
    - ''
  - - vec_env
    - dummy
