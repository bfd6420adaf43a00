# Standard grid: the paper's 300-step episodes, 500 episodes (the most that fits 150 min on
# 2 cores for 60 runs, docs/profiles.md), width 64, 5 seeds; the readings at their defaults
# (docs/readings.md). Tables 4 and 5 need 12 configurations per seed: 60 runs.
name: standard
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [random, dynamic]
  reward: [all, target_obstacle, energy_time]
  seed: [0, 1, 2, 3, 4]
studies:
  # Table 4 / Fig. 9: action-selection strategy, full reward.
  table4:
    reward: [all]
  # Table 5 / Fig. 10: reward subsets, dynamic strategy.
  table5:
    strategy: [dynamic]
overrides: {}
