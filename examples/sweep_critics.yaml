# MAD3PG against MADDPG and DDPG on two larger graphs, three seeds each (18 runs; about 8 h
# on 2 cores). Run: mad3pg sweep examples/sweep_critics.yaml   (add --dry-run to list them)
out: sweeps/critics
jobs: 2
threads: 1
grid:
  algo: [mad3pg, maddpg, ddpg]
  topology: [tree-10, chain-20]
  seed: [0, 1, 2]
fixed:
  episodes: 25000
  reward: private
