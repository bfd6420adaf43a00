# CrossQ as a remedies arm: Bhatt, Palenicek, Belousov, Argus, Amiranashvili, Brox &
# Peters 2024, "CrossQ: Batch Normalization in Deep RL for Greater Sample Efficiency and
# Simplicity": SAC's two Q-critics with BatchRenorm and no target networks, Q(s, a) and
# Q(s', a') in one forward (the statistics of the mixture), the actor and α every 3rd
# update, α tuned; TorchRL's CrossQLoss, harness/training/algos/torchrl_crossq.py,
# docs/remedies.md. A target from the live, batch-normalised critics against the
# overestimation at π(s) that docs/remedies.md ("Why") found. No remedy, dynamic, reward
# all, seeds 0-2, the standard profile: beside remedies.yaml's `none` arm (same seeds,
# same experiment `remedies`). A grid of its own, as remedies_redq.yaml (the torchrl-*
# learners refuse the learner-side remedies); this file's runs are new (3 runs), every
# run of remedies.yaml and remedies_redq.yaml keeps its config hash.
#
#   harness grid ablations/remedies_crossq.yaml     # then: harness report remedies
name: remedies
profile: standard
axes:
  algo: [torchrl-crossq]
  strategy: [dynamic]
  reward: [all]
  seed: [0, 1, 2]
studies:
  crossq: {}
overrides: {}
