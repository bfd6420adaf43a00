# Paper grid: Table 3 budgets exactly (5000 episodes x 300 steps), 5 seeds, for a cluster
# (harness grid ablations/paper.yaml --backend ray --ray-address auto). 60 runs.
name: paper
profile: paper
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
