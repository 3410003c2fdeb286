# FlowerRL, the single-loop baseline: one critic Q(h, a), projection and expert trained together.
# File paths (pretrained, demonstrations) are read relative to this file's folder, from any working directory.
#   python train.py --algo flower_rl --env CalvinReplica-D-v0 --conf-file zoo_configs/flower_rl.yml --seed 0
CalvinReplica-D-v0:
  n_timesteps: 4000
  policy: 'VLAPolicy'
  # the base's env: relative actions added to the clamped target, and the layout a perception module would report
  env_kwargs: {obs_mode: state, action_chunk: 10, action_reference: clamped, layout_obs: true}
  pretrained: '../checkpoints/sft_markov_abc_bottleneck/policy.pt'
  policy_delay: 2
  buffer_size: 100000
  learning_starts: 500
  batch_size: 64
  actor_warmup_steps: 1000
  gamma: 0.99
  tau: 0.005
  latent_noise: 0.05
  action_noise_std: 0.1
  critic_lr: 0.0003
  recipe: 'default'

# The real-robot replicas, with the same budget and recipe as zoo_configs/tempo.yml's entries.
BlockSlide-v0: &realworld
  n_timesteps: 1500
  policy: 'VLAPolicy'
  env_kwargs: {obs_mode: state, action_chunk: 10}
  pretrained: '../checkpoints/sft_state_blockslide/policy.pt'
  demonstrations: '../../data/blockslide'
  policy_delay: 2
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
