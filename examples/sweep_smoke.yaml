# A seconds-long smoke test of the sweep machinery: 4 tiny runs.
out: sweeps/smoke
jobs: 1
grid:
  algo: [mad3pg, ppo]
  seed: [0, 1]
fixed:
  episodes: 8
  num_envs: 4
  eval_every: 4
  eval_episodes: 4
  final_eval_episodes: 4
