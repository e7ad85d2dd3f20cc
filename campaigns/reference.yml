# The reference-policy rows of campaigns/paper.yml alone: the four policies that need no training, on the same
# scenarios and test episodes and into the same output folder. Their cell definitions (and so their hashes) are
# those of paper.yml (a reference cell's definition holds no budget or zoo default), so paper.yml counts these
# cells as done and does not run them again.
#
#   python -m sb3_irp.campaign run campaigns/reference.yml

output: ../results/campaign

methods:
  zero: {policy: zero}
  random: {policy: random}
  lane_keeper: {policy: lane_keeper}
  lattice: {policy: lattice}

scenarios: [irp-obstacles-v0, irp-traffic-v0, irp-lane-change-v0, irp-overtake-v0]
seeds: [0]

# unused by reference policies; the campaign format requires it
budget: {n_timesteps: 60000}

evaluation: {episodes: 200, seed: 10000}
