# The paper's grid reduced to fit 20 minutes on a 2-core machine (issue 19's `make
# bench-paper-quick`): every method of experiments/paper.yaml on all three scenarios, one seed,
# 6400 env steps per trained cell (4 rollouts of 1600; the paper trains for 1e5), the teacher's
# closed loop for one short round, and the full grid's test: the same 100 test episodes
# (seeds 10000+k) and 100 on held-out traffic, so that its ranking of the methods can be set
# against the full grid's, pair by pair, by bench/paper_rank.py.
#
#   make bench-paper-quick      # this grid into results/paper-quick/, then the ranking check
#
# Its cells are not the full grid's: a shorter budget, curve points every 1600 steps, and the
# teacher alone after one loop round of 50 + 50 episodes (paper.yaml: 5 rounds of 100 + 100).
# Wall time measured in bench/results/paper-quick.md.
name: paper-quick
methods: [dqn, a2c, recurrent-ppo, teacher-only, la-ppo, a-ppo, v-ppo]
scenarios: [intersection, merge, highway]
seeds: [0]
steps: 6400
num_envs: {la-ppo: 16, a-ppo: 16, v-ppo: 16, default: 1}
eval:
  episodes: 100
  every: 1600
  curve_episodes: 5
  seed: 10000
teacher:
  backend: rule
overrides:
  teacher-only:
    loop_rounds: 1
    loop_episodes: 50
    loop_validation_episodes: 50
