# The paper's own numbers, as data (paper/paper.txt §5.2, Tables 4 and 5, and the abstract).
# Rates are in percent, rewards are mean episode returns over 5000 training episodes.
source: >-
  An Efficiently Convergent Deep Reinforcement Learning-Based Trajectory Planning Method
  for Manipulators in Dynamic Environments, §5.2 (Tables 4 and 5) and abstract.
episodes: 5000
# §5.1: "each episode having 300 steps" (MAX_STEPS, Table 2)
max_steps: 300

# Table 4: reward `all`, algorithm x action-selection strategy.
table4:
  ddpg:
    random: {success_rate: 1.60, average_reward: -111.25}
    dynamic: {success_rate: 74.32, average_reward: 80.70}
  td3:
    random: {success_rate: 4.04, average_reward: -197.42}
    dynamic: {success_rate: 85.42, average_reward: 93.30}
  sac:
    random: {success_rate: 10.60, average_reward: -78.26}
    dynamic: {success_rate: 93.22, average_reward: 133.16}

# Table 5: strategy `dynamic`, algorithm x reward subset.
table5:
  ddpg:
    target_obstacle: {success_rate: 68.82, average_reward: 53.92, std: 66.23}
    energy_time: {success_rate: 17.58, average_reward: 19.35, std: 40.38}
    all: {success_rate: 74.32, average_reward: 80.70, std: 29.25}
  td3:
    target_obstacle: {success_rate: 76.86, average_reward: 51.69, std: 85.21}
    energy_time: {success_rate: 51.28, average_reward: 33.02, std: 65.00}
    all: {success_rate: 85.42, average_reward: 93.30, std: 36.98}
  sac:
    target_obstacle: {success_rate: 83.86, average_reward: 87.14, std: 41.45}
    energy_time: {success_rate: 73.76, average_reward: 67.15, std: 31.21}
    all: {success_rate: 93.22, average_reward: 133.16, std: 18.02}

# §5.2.1: "started to converge approximately 3000, 1500, and 1000 episodes" (dynamic,
# reward all); the random strategy "does not converge well" within 5000 episodes.
convergence_dynamic: {ddpg: 3000, td3: 1500, sac: 1000}

# Headline claims (abstract, §5.2, conclusion). `low`/`high` are the paper's range over
# the algorithms (and, for the std, over the two comparisons). reports/claims.py checks
# that the ranges derivable from the tables above are reproduced by the stated rule.
claims:
  convergence_speedup:
    text: "dynamic strategy converges 3-5x faster than random (reward all)"
    rule: "convergence episode random / convergence episode dynamic"
    unit: "x"
    low: 3.0
    high: 5.0
  success_gain:
    text: "success rate +72.72-82.62 points, dynamic - random (Table 4)"
    rule: "success rate dynamic - success rate random (percentage points)"
    unit: "points"
    low: 72.72
    high: 82.62
  reward_gain:
    text: "mean reward up +147 to +270 % (the paper's \"1.47-2.70 times\"), dynamic vs random (Table 4)"
    rule: "(average reward dynamic - average reward random) / |average reward random|"
    unit: "x"
    low: 1.47
    high: 2.70
  std_reduction:
    text: "std of the return down 27.56-56.60 %, reward all vs the other two subsets (Table 5)"
    rule: "(std other - std all) / std other, in percent"
    unit: "%"
    low: 27.56
    high: 56.60
