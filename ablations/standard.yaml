# Standard grid: the paper's 300-step episodes, 500 episodes (the most that fits 150 min on
# 2 cores for 60 runs, docs/profiles.md), width 64; docs/readings.md for the readings.
# Tables 4 and 5 (default readings, 5 seeds) need 12 configurations per seed: 60 runs.
# The readings ablation (Table 4's configurations, 3 seeds, one reading changed at a
# time) adds 18 runs with Eq. 11's far branch read as the prose says and 6 SAC runs with
# a tuned alpha: 84 runs in all.
name: standard
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [random, dynamic]
  reward: [all, target_obstacle, energy_time]
  seed: [0, 1, 2, 3, 4]
  r_time_far: [equation, prose]
  sac_alpha: [fixed, tuned]
studies:
  # Table 4 / Fig. 9: action-selection strategy, full reward.
  table4:
    reward: [all]
    r_time_far: [equation]
    sac_alpha: [fixed]
  # Table 5 / Fig. 10: reward subsets, dynamic strategy.
  table5:
    strategy: [dynamic]
    r_time_far: [equation]
    sac_alpha: [fixed]
  # Readings ablation on Table 4's configurations: R_time's far branch (Eq. 11 / prose).
  r_time_far:
    reward: [all]
    seed: [0, 1, 2]
    sac_alpha: [fixed]
  # Readings ablation: SAC's alpha held at Table 3's 0.9 or tuned from it.
  sac_alpha:
    algo: [sac]
    reward: [all]
    seed: [0, 1, 2]
    r_time_far: [equation]
overrides: {}
