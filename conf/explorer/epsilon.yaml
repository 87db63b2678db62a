# Parameterized epsilon-greedy (Hausknecht & Stone 2016): with probability epsilon a uniform action
# with uniform parameters; otherwise exploit. Epsilon falls linearly from eps_start to eps_end.
defaults:
  - epsilon_schema
  - _self_

eps_start: 1.0
eps_end: 0.1
anneal_steps: 1000   # decisions (H&S: 10,000 updates, for far longer runs than the 4000 steps here)
mode: greedy         # greedy: argmax Q; softmax: softmax(beta Q)
beta: 4.0            # softmax mode only
sigma: 0.0           # 0: exploit with theta itself; > 0: N(theta, sigma^2)
