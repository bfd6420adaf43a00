# REDQ as a remedies arm (issue 38): Chen, Wang, Zhou & Ross 2021, "Randomized Ensembled
# Double Q-Learning": 10 Q-critics, each trained towards the min over a random 2 of their
# targets, α tuned; TorchRL's REDQLoss at UTD 1 (the loop makes one update an env step),
# harness/training/algos/torchrl_redq.py, docs/remedies.md. An ensemble-min target against
# the overestimation at π(s) that docs/remedies.md ("Why") found. No remedy, dynamic,
# reward all, seeds 0-2, the standard profile: beside remedies.yaml's `none` arm (same
# seeds, same experiment `remedies`). A grid of its own, not a study of remedies.yaml:
# a grid's every axis value must build for every algo on its axis, and the torchrl-*
# learners refuse the learner-side remedies (critic_norm, bc_alpha, ...); this file's
# runs are new (3 runs), every run of remedies.yaml keeps its config hash.
#
#   harness grid ablations/remedies_redq.yaml     # then: harness report remedies
name: remedies
profile: standard
axes:
  algo: [torchrl-redq]
  strategy: [dynamic]
  reward: [all]
  seed: [0, 1, 2]
studies:
  redq: {}
overrides: {}
