# Remedies for learning from the guide (issue 22; docs/remedies.md says what each does and
# where it comes from): Table 4's dynamic configurations (reward all), with no remedy
# (the paper's method) and with each remedy alone, 3 seeds. The studies pin every other
# remedy at its default. 9 arms x 3 algorithms x 3 seeds: 81 runs; then the best two
# combined (issue 22: no remedy alone made SAC's greedy policy reach the target):
# layernorm + bc, the two that kept every SAC run healthy, bc being the one that reached
# at all (bc_fade ends the anchor with the guide): 10 arms, 90 runs.
# The standard profile (500 episodes x 300 steps, width 64): ~13 M member-steps, hours on
# 2 cores (remedies_early.yaml is its first 60 episodes). The warm-up is 10,000 steps
# (TD3's reference practice: 10^4 to 2.5 x 10^4).
name: remedies
profile: standard
axes:
  algo: [ddpg, td3, sac]
  strategy: [dynamic, handover]
  reward: [all]
  seed: [0, 1, 2]
  critic_norm: [none, layernorm]
  bc_alpha: [null, 2.5]
  bc_fade: [false, true]
  target_clip: [false, true]
  bootstrap_guide: [false, true]
  warmup_steps: [0, 10000]
  noise_after_blend: [false, true]
studies:
  none:
    critic_norm: [none]
    bc_alpha: [null]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [dynamic]
  layernorm:
    critic_norm: [layernorm]
    bc_alpha: [null]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [dynamic]
  bc:
    critic_norm: [none]
    bc_alpha: [2.5]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [dynamic]
  bc_fade:
    critic_norm: [none]
    bc_alpha: [2.5]
    bc_fade: [true]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [dynamic]
  target_clip:
    critic_norm: [none]
    bc_alpha: [null]
    bc_fade: [false]
    target_clip: [true]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [dynamic]
  bootstrap_guide:
    critic_norm: [none]
    bc_alpha: [null]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [true]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [dynamic]
  warmup:
    critic_norm: [none]
    bc_alpha: [null]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [10000]
    noise_after_blend: [false]
    strategy: [dynamic]
  noise_after_blend:
    critic_norm: [none]
    bc_alpha: [null]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [true]
    strategy: [dynamic]
  handover:
    critic_norm: [none]
    bc_alpha: [null]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [handover]
  layernorm_bc:
    critic_norm: [layernorm]
    bc_alpha: [2.5]
    bc_fade: [false]
    target_clip: [false]
    bootstrap_guide: [false]
    warmup_steps: [0]
    noise_after_blend: [false]
    strategy: [dynamic]
overrides: {}
