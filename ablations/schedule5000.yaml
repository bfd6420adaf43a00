# The paper's schedule whole (issue 36, item 4): 5000 episodes x 300 steps, the blend
# rate episode/5000 (Eq. 4), width 64 / batch 64 (the paper's width, 256, is costed in
# docs/profiles.md), every run with the 50-scenario final evaluation and its actors.
# Table 4 (3 algorithms x random/dynamic, reward all) with the paper's method and with
# the remedy that gets every greedy policy to the target (LayerNorm critics + TD3+BC) on
# both strategies (a random control for the remedy too), then Table 5's other reward
# subsets under the dynamic strategy with the paper's method: 60 + 30 = 90 runs.
# The arm: the kinematic one (joints set to q + v dt, ~4x cheaper a step): the
# arm-validation study (docs/environment.md, *The kinematic arm validated*) found both
# arms agree on all 6 rows of Table 4's dynamic configurations; a kinematic-arm run is
# another configuration (env.arm enters the hash), its numbers are not the dynamic arm's.
# Run a sitting at a time, one algorithm's study at a time (its runs share a network shape
# and train as one population, up to 20; the remedy's LayerNorm critics are another shape):
#   harness grid ablations/schedule5000.yaml --study table4 --where algo=td3 \
#     --max-hours 2 --export exports/schedule5000
# `--dry-run --max-hours H` says what fits in H hours; then --study table4_remedy, table5.
name: schedule5000
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [random, dynamic]
  reward: [all, target_obstacle, energy_time]
  seed: [0, 1, 2, 3, 4]
  critic_norm: [none, layernorm]
  bc_alpha: [null, 2.5]
studies:
  table4:
    reward: [all]
    critic_norm: [none]
    bc_alpha: [null]
  table4_remedy:
    reward: [all]
    critic_norm: [layernorm]
    bc_alpha: [2.5]
  table5:
    strategy: [dynamic]
    reward: [target_obstacle, energy_time]
    critic_norm: [none]
    bc_alpha: [null]
overrides:
  episodes: 5000
  schedule_episodes: 5000
  eval_every: 100
  checkpoint_every: 50
  env_options:
    arm: kinematic
