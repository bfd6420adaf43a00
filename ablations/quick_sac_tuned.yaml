# The quick grid's SAC cells with α tuned from 0.9 (sac_alpha: tuned), the reading the
# first quick study (reports/reference/quick, before populations) ran with: it lets the
# population engine's SAC be compared with the old loop's. 12 runs.
name: quick_sac_tuned
profile: quick
axes:
  algo: [sac]
  strategy: [random, dynamic]
  reward: [all, target_obstacle, energy_time]
  seed: [0, 1, 2]
studies:
  table4:
    reward: [all]
  table5:
    strategy: [dynamic]
overrides:
  sac_alpha: tuned
