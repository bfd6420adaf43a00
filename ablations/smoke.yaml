# Smoke grid: seconds per run, for tests and for checking the pipeline end to end.
# The two studies are the paper's Table 4 and Table 5; together they need
# 3 x 2 + 3 x 3 - 3 = 12 configurations per seed (the 3 dynamic/all runs are shared).
name: smoke
profile: smoke
axes:
  algo: [ddpg, td3, sac]
  strategy: [random, dynamic]
  reward: [all, target_obstacle, energy_time]
  seed: [0]
studies:
  # Table 4 / Fig. 9: action-selection strategy, full reward.
  table4:
    reward: [all]
  # Table 5 / Fig. 10: reward subsets, dynamic strategy.
  table5:
    strategy: [dynamic]
overrides: {}
