# The learners validated against a peer library on a task whose results are known:
# DDPG, TD3 and SAC, ours and stable-baselines3's (sb3-*, the optional peers extra), on
# Pendulum-v1 with rl-baselines3-zoo's hyper-parameters for it (hyperparams/{ddpg,td3,
# sac}.yml at zoo commit 22e3ff2; its benchmark.md, 20k steps: DDPG -152 ± 94,
# TD3 -152 ± 90, SAC -157 ± 89). docs/validation.md has the mapping table and the
# settings ours cannot take (zoo's net_arch [400, 300], learning_starts 10000).
# torchrl-*: the same three as TorchRL LossModules trained as a population
# (harness/training/algos/torchrl_loss.py, docs/training.md "Add an algorithm"), beside
# ours and SB3's; studies torchrl_ddpg_td3 and torchrl_sac (new runs: every earlier run
# keeps its config hash). torchrl_redq: REDQ (Chen et al. 2021; TorchRL's REDQLoss, 10
# critics, target min over 2, at UTD 1; harness/training/algos/torchrl_redq.py) with SAC's
# settings (its α tuned from alpha_init, as REDQ always does). torchrl_crossq: CrossQ
# (Bhatt et al. 2024; TorchRL's CrossQLoss, BatchRenorm critics, no target networks,
# the actor and α every 3rd update; harness/training/algos/torchrl_crossq.py) with SAC's
# settings (lr 1e-3 and batch 256 are the paper's too; the critics' width 256, not 2048),
# beside its peer sb3-crossq (sb3-contrib's CrossQ, the same mapping: docs/validation.md).
#
#   harness grid ablations/validation.yaml      # then: harness report validation
name: validation
profile: paper
axes:
  algo: [ddpg, td3, sac, sb3-ddpg, sb3-td3, sb3-sac, sb3-crossq, torchrl-ddpg, torchrl-td3,
         torchrl-sac, torchrl-redq, torchrl-crossq]
  strategy: [random]   # Pendulum has no guide; the peers have no guided strategy
  reward: [all]        # Pendulum's own reward
  seed: [0, 1, 2, 3, 4]
  # zoo's DDPG/TD3 and SAC settings differ here; each study takes its own.
  gamma: [0.98, 0.99]
  buffer_size: [200000, 1000000]
studies:
  ddpg_td3: {algo: [ddpg, td3, sb3-ddpg, sb3-td3], gamma: [0.98], buffer_size: [200000]}
  sac: {algo: [sac, sb3-sac], gamma: [0.99], buffer_size: [1000000]}
  torchrl_ddpg_td3: {algo: [torchrl-ddpg, torchrl-td3], gamma: [0.98], buffer_size: [200000]}
  torchrl_sac: {algo: [torchrl-sac], gamma: [0.99], buffer_size: [1000000]}
  torchrl_redq: {algo: [torchrl-redq], gamma: [0.99], buffer_size: [1000000]}
  torchrl_crossq: {algo: [torchrl-crossq, sb3-crossq], gamma: [0.99], buffer_size: [1000000]}
overrides:
  env: Pendulum-v1
  episodes: 100          # x 200 steps = zoo's n_timesteps 20000
  max_steps: 200         # Pendulum-v1's own time limit
  lr: 0.001              # zoo: learning_rate 1e-3 (all three)
  batch_size: 256        # SB3's default (zoo sets none)
  tau: 0.005             # SB3's default
  hidden: 256            # both sides [256, 256]; zoo's DDPG/TD3 use [400, 300]
  updates_per_step: 1    # zoo: train_freq 1, gradient_steps 1
  policy_delay: 2        # TD3 (SB3's default)
  noise_mu: 0.1          # zoo: noise_type normal, noise_std 0.1, held constant
  noise_kappa: 0.0
  noise_floor: 0.1
  sac_alpha: tuned       # SB3's ent_coef 'auto' (target entropy -|A|), from alpha 1.0
  alpha_init: 1.0
  eval_every: 10         # greedy evaluation every 2000 steps
  eval_episodes: 10      # on 10 fixed scenarios
  checkpoint_every: 25
  gif: false             # classic-control rendering needs pygame
