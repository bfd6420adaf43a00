# Table 4 asked again with a sound learner (issue 37, item 4): the remedy that gets every
# algorithm's greedy policy to the target in the remedies study (LayerNorm critics +
# TD3+BC, docs/remedies.md), on both strategies, so the dynamic strategy is compared with
# a random control under the same learner; and DDPG with LayerNorm alone (its other arm
# that succeeds alone), on both strategies. The standard profile (500 episodes x 300
# steps, width 64, the dynamic arm), 5 seeds, reward all. Every run ends with the
# 50-scenario final evaluation (final and best actors, guide and rest beside).
# The dynamic seeds 0-2 of layernorm_bc repeat configurations of exports/remedies (same
# config hashes): retrained for their actors and final evaluations, and compared with the
# committed curves (reports/reference/sound/PROVENANCE.md).
# 3 algorithms x 2 strategies x 5 seeds + DDPG x 2 x 5 = 40 runs; populations of 6
# (seeds 0-2) first: `--where seed=0 --where seed=1 --where seed=2`, then seeds 3-4.
name: sound
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [random, dynamic]
  reward: [all]
  seed: [0, 1, 2, 3, 4]
  critic_norm: [layernorm]
  bc_alpha: [null, 2.5]
studies:
  layernorm_bc:
    bc_alpha: [2.5]
  layernorm:
    algo: [ddpg]
    bc_alpha: [null]
