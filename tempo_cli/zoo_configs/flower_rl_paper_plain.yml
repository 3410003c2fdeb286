# FlowerRL with the paper_plain recipe (no warm-up, target clip, BC anchor or gradient clip).
# File paths (pretrained, demonstrations) are read relative to this file's folder, from any working directory.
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
  gamma: 0.99
  tau: 0.005
  latent_noise: 0.05
  action_noise_std: 0.1
  critic_lr: 0.0003
  recipe: 'paper_plain'
