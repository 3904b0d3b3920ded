# The paper's protocol (Implementation Details and the comparison Table): every method, all
# three scenarios, at least 1e5 env steps per trained model, an evaluation every 500 steps,
# MLP 128x128 everywhere, 3 seeds.
#
#   telldrive experiment experiments/paper.yaml [--jobs N]       # results/paper/
#
# Cost (estimated from the measurement in experiments/quick.yaml, ~24 ms of CPU per training
# step averaged over the scenarios): 6 trained methods x 3 scenarios x 3 seeds = 54 cells of
# 1e5 steps, 5.4e6 steps, ~36 core-hours; curve points (200 per SB3 cell, 63 per cell of ours,
# 5 episodes each) ~7 core-hours; final tests (57 cells x 100 episodes) ~1 core-hour. About 44
# core-hours: ~22 hours on a 2-core machine (--jobs 2), ~3 hours on 16 cores. Resumable:
# interrupt it (Ctrl-C) and run the same command again.
name: paper
methods: [dqn, a2c, recurrent-ppo, teacher-only, la-ppo, a-ppo, v-ppo]
scenarios: [intersection, merge, highway]
seeds: [0, 1, 2]
steps: 100000
num_envs: 1
eval:
  episodes: 100       # the final test of every model, for the table
  every: 500          # env steps between learning-curve points
  curve_episodes: 5
  seed: 10000         # test episode k uses seed 10000 + k, for every method
  # heldout_episodes defaults to episodes: every final policy is also tested on its scenario's
  # held-out traffic (telldrive.experiments.config.HELDOUT_TRAFFIC: denser, 30% abnormal drivers)
# The paper's teacher is GPT-4o-mini. The rule expert is the offline default; for the LLM:
#   teacher: {backend: openai, base_url: https://api.openai.com/v1, model: gpt-4o-mini,
#             api_key_env: OPENAI_API_KEY}
teacher:
  backend: rule
