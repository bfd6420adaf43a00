# The two cases of the diagnostics issue (13), rerun at their budget: seed 0, 300 episodes
# of 300 steps, width 64, dynamic strategy, reward `all`; SAC with its alpha tuned from 0.9
# (the behaviour the issue saw), TD3 as it is. The health rules (docs/health.md) should
# flag both; reports/reference/diagnostics/ says what they flag.
name: diagnostics
profile: standard
axes:
  algo: [sac, td3]
  strategy: [dynamic]
  reward: [all]
  seed: [0]
  sac_alpha: [tuned]
overrides:
  episodes: 300
