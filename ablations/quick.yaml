# Quick grid: the default study on a 2-core machine (profile quick, 3 seeds).
# Tables 4 and 5 need 12 configurations per seed: 36 runs.
name: quick
profile: quick
axes:
  algo: [ddpg, td3, sac]
  strategy: [random, dynamic]
  reward: [all, target_obstacle, energy_time]
  seed: [0, 1, 2]
studies:
  # Table 4 / Fig. 9: action-selection strategy, full reward.
  table4:
    reward: [all]
  # Table 5 / Fig. 10: reward subsets, dynamic strategy.
  table5:
    strategy: [dynamic]
overrides: {}
