# la-ppo at the paper's budget (1e5 env steps, 3 seeds, the intersection) with the smaller
# observation of experiments/lappo-rule-vc2-3e4.yaml: the Kinematics rows of the ego vehicle
# and its nearest vehicle only (observation.vehicles_count 2 instead of 10), then the 8
# ego-state rows. Everything else is the paper grid's la-ppo cell (experiments/paper.yaml:
# the rule teacher, curve points every 500 steps on 5 episodes, 100 test episodes on seeds
# 10000+k and the same seeds on held-out traffic), so bench/pair_cells.py pairs it episode
# for episode with every cell of bench/results/paper-grid.
#
#   python -m telldrive.cli experiment experiments/lappo-rule-vc2-1e5.yaml --out runs/lappo-vc2
#
# Results: bench/results/dagger.md.
name: lappo-rule-vc2-1e5
methods: [la-ppo]
scenarios: [intersection]
seeds: [0, 1, 2]
steps: 100000
num_envs: {la-ppo: 16, default: 1}
env_config:
  observation: {vehicles_count: 2}
eval:
  episodes: 100
  every: 500
  curve_episodes: 5
  seed: 10000
teacher:
  backend: rule
