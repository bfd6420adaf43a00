# The kinematic arm validated against the dynamic one (issue 36, item 1): Table 4's
# dynamic configurations (reward all) with no remedy (the paper's method) and with the
# best remedy (LayerNorm critics + TD3+BC), 3 seeds, the standard profile (500 episodes
# x 300 steps, width 64), on the kinematic arm (env.arm: joints set to q + v dt, no
# dynamics step; docs/environment.md). The dynamic-arm half of the comparison is the
# remedies study's `none` and `layernorm_bc` arms (exports/remedies), imported, not rerun:
# `.venv/bin/python -m reports.arm_compare` puts the two side by side.
# 3 algorithms x 2 arms x 3 seeds = 18 runs, one population of 6 per algorithm.
name: arm_kinematic
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [dynamic]
  reward: [all]
  seed: [0, 1, 2]
  critic_norm: [none, layernorm]
  bc_alpha: [null, 2.5]
studies:
  none:
    critic_norm: [none]
    bc_alpha: [null]
  layernorm_bc:
    critic_norm: [layernorm]
    bc_alpha: [2.5]
overrides:
  env_options:
    arm: kinematic
