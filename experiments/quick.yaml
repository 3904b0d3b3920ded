# The paper's grid at a budget that fits a 2-core machine in about an hour: every method, all
# three scenarios, 2 seeds, 6400 env steps per trained cell (4 rollouts of 1600; the paper
# trains for 1e5), 20 test episodes. A smoke-level reproduction, not the paper's protocol
# (experiments/paper.yaml is).
#
#   telldrive experiment experiments/quick.yaml --jobs 2         # results/quick/
#
# Sizing (measured 2026-12-13 on this machine, experiment of one 1600-step intersection cell
# per method, 2 jobs): 282 CPU-s for 9600 training steps plus ~2400 evaluation steps and 8
# process starts, i.e. ~21 ms of CPU per intersection step all-in (~48 steps/s per core; the
# wall-clock rate was 10-14 steps/s per cell only because 4 other agents shared the 2 cores).
# Per step, from bench/results/env-throughput.md, merge costs ~0.7x and highway ~1.15x an
# intersection step; learning adds ~5-15% (DQN and la-ppo the most). For this grid: 36 trained
# cells x 6400 steps at ~24 ms = ~5500 CPU-s, final tests 39 cells x 20 episodes ~ 530 CPU-s,
# curve points ~430 CPU-s, process starts ~180 CPU-s: ~6700 CPU-s, i.e. 55-65 minutes on
# 2 free cores (--jobs 2).
name: quick
methods: [dqn, a2c, recurrent-ppo, teacher-only, la-ppo, a-ppo, v-ppo]
scenarios: [intersection, merge, highway]
seeds: [0, 1]
steps: 6400
num_envs: 1
eval:
  episodes: 20
  every: 800
  curve_episodes: 3
  seed: 10000
  # heldout_episodes defaults to episodes: every final policy is also tested on its scenario's
  # held-out traffic (telldrive.experiments.config.HELDOUT_TRAFFIC: denser, 30% abnormal drivers)
teacher:
  backend: rule
