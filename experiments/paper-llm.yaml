# The paper's DiLu-like row (issue 19): the LLM teacher alone, driving every step, on the same
# test episodes as experiments/paper.yaml (seeds 10000+k; held-out traffic on the same seeds),
# with a real local model, since no hosted LLM is reachable here:
#
#   make llm-local                      # llama.cpp's server, SmolLM2-135M-Instruct, port 8080
#   python bench/paper_grid.py run --config experiments/paper-llm.yaml \
#       --dest bench/results/paper-grid-llm              # or: make bench-paper-llm
#
# A 135M-parameter model answers in 2-3 s per decision on 2 cores (an intersection episode
# asks it about 7 times, a merge episode about 14; 57 minutes for this file's 120 episodes,
# bench/results/paper-table.md), so this row has fewer episodes
# than the grid's 100: the first `eval.episodes` of the grid's test episodes, which
# bench/results/paper-table.md pairs with every method's same episodes. With the small prompt
# (no chain of thought, one line "Decision: <action>") and 24 tokens per reply; the v1 prompt's
# chain of thought makes such a model walk through the steps without naming a decision
# (bench/results/llm-teacher.md). For a hosted model, point base_url/model at it and drop
# prompt_version and max_tokens.
name: paper-llm
methods: [teacher-only]
scenarios: [intersection, merge, highway]
seeds: [0]
steps: 100000
eval:
  episodes: 20
  heldout_episodes: 20
  seed: 10000
teacher:
  backend: openai
  base_url: http://127.0.0.1:8080/v1
  model: local
  prompt_version: small
  max_tokens: 24
  timeout_s: 120
  max_retries: 1
