# TEMPO on the CALVIN replica (rl-zoo3 format: keyed by env id). Post-trains a saved VLAPolicy (train.py --algo sft).
# File paths (pretrained, demonstrations) are read relative to this file's folder, from any working directory.
#   python train.py --algo tempo --env CalvinReplica-D-v0 --conf-file zoo_configs/tempo.yml --seed 0
# Keys other than rl-zoo3's (n_timesteps, policy, env_kwargs, ...) are TEMPO's constructor arguments.
# CPU-sized (the README's measured runs: ~15 min on one core): 4000 chunks, batch 64, actors after 1000 critic
# updates. The paper's scale is hours here: n_timesteps 20000 and batch_size 256 (--hyperparams overrides them).
CalvinReplica-D-v0:
  n_timesteps: 4000             # chunks (one RL step = one 10 x 7 chunk); CPU-sized, see above
  policy: 'VLAPolicy'
  # the base's env: relative actions added to the clamped target, and the layout a perception module would report
  env_kwargs: {obs_mode: state, action_chunk: 10, action_reference: clamped, layout_obs: true}
  pretrained: '../checkpoints/sft_markov_abc_bottleneck/policy.pt'
  update_ratio: '5:1'           # rho = f_a / f_s (eq. 14): d_s = 10 with N_a = N_s = 1, d_a = 2
  n_action_updates: 1
  n_semantic_updates: 1
  action_policy_delay: 2
  buffer_size: 100000
  learning_starts: 500
  batch_size: 64
  actor_warmup_steps: 1000
  gamma: 0.99
  tau: 0.005
  latent_noise: 0.05
  action_noise_std: 0.1
  critic_lr: 0.0003
  recipe: 'default'             # critic warm-up, targets clipped to [0, 1], BC anchor (mean|Q| floored at 1), actor grad clip (docs/design.md §3b)

# The real-robot replicas (envs/realworld.py, Fig. 4), CPU-sized: 1500 chunks, actors after 400 critic updates, the
# 60 recorded demonstrations mixed into replay. Record them and pretrain first (README, "The real-robot tasks").
BlockSlide-v0: &realworld
  n_timesteps: 1500
  policy: 'VLAPolicy'
  env_kwargs: {obs_mode: state, action_chunk: 10}
  pretrained: '../checkpoints/sft_state_blockslide/policy.pt'
  demonstrations: '../../data/blockslide'
  update_ratio: '5:1'
  n_action_updates: 1
  n_semantic_updates: 1
  action_policy_delay: 2
  buffer_size: 100000
  learning_starts: 200
  batch_size: 64
  actor_warmup_steps: 400
  gamma: 0.99
  tau: 0.005
  latent_noise: 0.05
  action_noise_std: 0.1
  critic_lr: 0.0003
  recipe: 'default'
CarRetrieval-v0:
  <<: *realworld
  pretrained: '../checkpoints/sft_state_carretrieval/policy.pt'
  demonstrations: '../../data/carretrieval'
