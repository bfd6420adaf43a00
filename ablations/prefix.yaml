# The paper's own schedule (Eq. 4 with MAX_EPISODE = 5000, Table 3) as an exact prefix:
# Table 4's configurations (3 algorithms x random/dynamic, reward all) x 5 seeds, run for
# the first 1000 episodes (SAC's claimed convergence episode) of the paper's 5000, at the
# standard profile's 300-step episodes and width 64. The blend rate goes from 1/5000 to
# 0.2: the guide still leads, as in the paper's first fifth. 30 runs, ~9 M member-steps:
# hours on 2 cores (resume by config hash; docs/remedies.md).
# Second arm (issue 22: "the best remedy as a second arm if one works"): the remedies
# study's layernorm + bc (LayerNorm critics + TD3+BC), the one arm whose greedy SAC policy
# reached the target at the last evaluation in every seed; dynamic only, 15 runs more.
name: prefix
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [random, dynamic]
  reward: [all]
  seed: [0, 1, 2, 3, 4]
  critic_norm: [none, layernorm]
  bc_alpha: [null, 2.5]
studies:
  table4:
    reward: [all]
    critic_norm: [none]
    bc_alpha: [null]
  layernorm_bc:
    strategy: [dynamic]
    critic_norm: [layernorm]
    bc_alpha: [2.5]
overrides:
  episodes: 1000
  schedule_episodes: 5000
