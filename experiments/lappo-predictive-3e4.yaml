# la-ppo guided by the predictive teacher at 3e4 env steps, 3 seeds, on the intersection (issue 18:
# does a better teacher make a better student?). Its twin, experiments/lappo-rule-3e4.yaml,
# differs only in the teacher; both test on the paper grid's episodes (seeds 10000+k, and the
# same seeds on held-out traffic), so bench/pair_cells.py pairs them episode for episode.
#
#   python -m telldrive.cli experiment experiments/lappo-predictive-3e4.yaml --out runs/lappo-3e4
#
# Results: bench/results/lappo-teachers.md.
name: lappo-predictive-3e4
methods: [teacher-only, la-ppo]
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
