# The paper's network width and batch (Table 3: 256 / 256) against the standard profile's
# 64 / 64 (issue 22): do they change the picture? Table 4's dynamic configurations
# (reward all, no remedy) x seeds 0-1, the first 60 episodes of a standard-profile run on
# its own 500-episode schedule (an exact prefix, like ablations/remedies_early.yaml, whose
# `none` study is the 64 / 64 side at the same budget). Read the mechanism table: the
# episode the actor saturates, the episode Q passes the return cap, the greedy reach.
# 6 runs, ~0.1 M member-steps at width 256: ~15 min of one core.
name: width256
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [dynamic]
  reward: [all]
  seed: [0, 1]
studies:
  paper_width:
    reward: [all]
overrides:
  episodes: 60
  schedule_episodes: 500
  hidden: 256
  batch_size: 256
