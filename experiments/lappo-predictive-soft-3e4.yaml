# la-ppo guided by the predictive teacher with softer advice: 0.15 instead of 0.05 left to each
# action other than its choice (`predict_others_p`), at 3e4 env steps, 3 seeds, on the
# intersection (issue 19: does the predictive-guided student fall below the rule-guided one
# because the teacher's probabilities are sharper?). The same cells as
# experiments/lappo-predictive-3e4.yaml otherwise; both test on the paper grid's episodes
# (seeds 10000+k, and the same seeds on held-out traffic), so bench/pair_cells.py pairs them
# episode for episode.
#
#   python -m telldrive.cli experiment experiments/lappo-predictive-soft-3e4.yaml --out runs/lappo-soft
#
# Results: bench/results/lappo-teachers.md.
name: lappo-predictive-soft-3e4
methods: [la-ppo]
scenarios: [intersection]
seeds: [0, 1, 2]
steps: 30000
num_envs: {la-ppo: 16, default: 1}
eval:
  episodes: 100
  every: 1600
  curve_episodes: 5
  seed: 10000
teacher:
  backend: predictive
overrides:
  la-ppo:
    teacher_params: {predict_others_p: 0.15}
