# la-ppo guided by the rule teacher at 3e4 env steps, 3 seeds, on the intersection, with a
# smaller observation: the Kinematics rows of the ego vehicle and its nearest vehicle only
# (observation.vehicles_count 2 instead of 10), then the 8 ego-state rows as by default. Its
# twin is experiments/lappo-rule-3e4.yaml (the default observation); both test on the paper
# grid's episodes (seeds 10000+k, and the same seeds on held-out traffic), so
# bench/pair_cells.py pairs them episode for episode. Why: a student fitted to the rule
# teacher's labels alone drives better with these rows than with all ten vehicles' rows
# (bench/results/dagger.md).
#
#   python -m telldrive.cli experiment experiments/lappo-rule-vc2-3e4.yaml --out runs/lappo-vc2
#
# Results: bench/results/dagger.md.
name: lappo-rule-vc2-3e4
methods: [teacher-only, la-ppo]
scenarios: [intersection]
seeds: [0, 1, 2]
steps: 30000
num_envs: {la-ppo: 16, default: 1}
env_config:
  observation: {vehicles_count: 2}
eval:
  episodes: 100
  every: 1600
  curve_episodes: 5
  seed: 10000
teacher:
  backend: rule
