!!python/object/apply:collections.OrderedDict
- - - algo
    - raif
  - - conf_file
    - /work/main/sb3_raif/zoo/hyperparams/raif.yml
  - - device
    - auto
  - - env
    - sb3_raif/Robosuite-Door-v0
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
    - buffer_size: 100000
      critic_lr: 0.0003
      learning_rate: 0.0003
      monitor_kwargs:
        info_keywords: !!python/tuple
        - is_success
        - episode_success
        override_existing: false
      preset: tiny
  - - log_folder
    - null
  - - n_eval_envs
    - 1
  - - n_timesteps
    - 20000
  - - save_freq
    - -1
  - - seed
    - 0
  - - trained_agent
    - ''
  - - vec_env
    - dummy
