# The paper's protocol (Implementation Details and the comparison Table): every method, all
# three scenarios, at least 1e5 env steps per trained model, an evaluation every 500 steps,
# MLP 128x128 everywhere, 3 seeds.
#
#   telldrive experiment experiments/paper.yaml [--jobs N]       # results/paper/
#
# Cost: 6 trained methods x 3 scenarios x 3 seeds = 54 cells of 1e5 steps. Our 27 cells (16
# batched envs) take about 12.5 minutes each alone on 2 cores (bench/results/train-wall.md,
# the intersection), about 6 hours in all. The 27 SB3 cells (one env on the batched
# simulator) take 23-35 minutes of one core each with their curve points and tests, about 13
# hours in all (bench/results/sb3-batched.md, projected from 2000-step runs). teacher-only
# runs once per scenario, its closed loop (below) included: 3-5 minutes each. Resumable:
# interrupt it (Ctrl-C) and run the same command again; across machines, `make bench-paper`
# keeps the finished cells in bench/results/paper-grid/ (docs/experiments.md).
name: paper
methods: [dqn, a2c, recurrent-ppo, teacher-only, la-ppo, a-ppo, v-ppo]
scenarios: [intersection, merge, highway]
seeds: [0, 1, 2]
steps: 100000
# Our methods train as `telldrive train` does by default (16 envs simulated in batches, where
# every 1e5-step learning result of bench/results was measured: learning-plateau.md,
# envs-16-vs-2.md); a la-ppo cell then takes about 12.5 minutes alone on 2 cores
# (train-wall.md), so run them with --jobs 1. The SB3 baselines keep one env (their vec envs
# step one env per process).
num_envs: {la-ppo: 16, a-ppo: 16, v-ppo: 16, default: 1}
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
overrides:
  # The teacher alone as the closed loop leaves it (issue 19: "teacher-only (rule, with its
  # closed loop)"): 5 rounds of drive, reflect, validate on seeds 100000+ / 200000+, then the
  # test on eval.seed + k (bench/results/teacher-loop.md measures the loop over rounds).
  teacher-only:
    loop_rounds: 5
