# Table II: "w/o expert update": the action actor never moves; only pi^s adapts.
# File paths (pretrained, demonstrations) are read relative to this file's folder, from any working directory.
CalvinReplica-D-v0:
  n_timesteps: 4000
  policy: 'VLAPolicy'
  # the base's env: relative actions added to the clamped target, and the layout a perception module would report
  env_kwargs: {obs_mode: state, action_chunk: 10, action_reference: clamped, layout_obs: true}
  pretrained: '../checkpoints/sft_markov_abc_bottleneck/policy.pt'
  update_ratio: '5:1'
  update_expert: false
  buffer_size: 100000
  learning_starts: 500
  batch_size: 64
  actor_warmup_steps: 1000
