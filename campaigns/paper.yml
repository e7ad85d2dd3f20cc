# The paper's campaign (Table 1 and Figure 5): every method on scenarios 1-4, training seeds 0-4, each final model
# evaluated on the 200 test episodes (seeds 10000-10199), plus the four reference policies (no training).
#
#   python -m sb3_irp.campaign run campaigns/paper.yml --max-hours 8     # resumable; --ray auto on a cluster
#   python -m sb3_irp.campaign status campaigns/paper.yml
#   python scripts/campaign_table.py results/campaign                    # table1.md, fig5.png, profile.png
#
# Format and resume semantics: docs/usage.md, "Campaigns". A method is a zoo algorithm (zoo_configs/<algo>.yml,
# the same defaults for every method) with `-params`-style overrides, or a reference policy.
# Not to be run before the method study has fixed the defaults and the budget: the test episodes are used once.

# relative to this file's folder
output: ../results/campaign

methods:
  ddpg_control: {algo: ddpg_control}   # Baseline 1: SB3 DDPG on control commands
  ddpg: {algo: ddpg}                   # Baseline 2: SB3 DDPG on trajectory goals
  rp: {algo: rp}                       # RP, at the YAML defaults
  irp: {algo: irp}                     # IRP, at the YAML defaults
  irp_up: {algo: irp_up}               # IRP+UP, at the YAML defaults
  # The paper's IRP and IRP+UP: the YAML already re-plans at every predicted step (replan_period unset, the
  # paper's form) but clips the bootstrap value (clip_bootstrap: true, not in the paper) and guides the actor by a
  # search (guide_candidates: 4, not in the paper) and floors the bootstrap value (bootstrap_floor: follow, not in the
  # paper) and filters the goal at action time (safety_filter: true, not in the paper); these rows drop all four,
  # and IRP+UP's row inflates by the env's
  # 2 sigma with one model for all participants (the YAML: 0.5 sigma, parked cars without process noise). (The
  # two critics of policy_kwargs are shared by every row, baselines included.)
  irp_paper:
    algo: irp
    params: {clip_bootstrap: false, guide_candidates: 0, bootstrap_floor: none}
    env_kwargs: {config: {safety_filter: false}}
  irp_up_paper:
    algo: irp_up
    params: {clip_bootstrap: false, guide_candidates: 0, bootstrap_floor: none}
    env_kwargs: {config: {k_sigma: 2.0, static_speed: 0.0, safety_filter: false}}
  # Baseline 2 in the paper's stack: the goal DDPG without the action-time safety filter (the zoo files filter every
  # goal-action method's goals; with the filter Baseline 2 rises from 5 to about 80 % validation success,
  # results/validation/period/README.md, eleventh slice, so both stacks are rows)
  ddpg_paper: {algo: ddpg, env_kwargs: {config: {safety_filter: false}}}
  # SB3's n-step DDPG on goals (the paper's "N-step SARSA" prior art of RP): n = the 3-s horizon in 0.2-s steps.
  # SB3 2.9.2's DDPG takes n_steps and then builds its NStepReplayBuffer (no replay_buffer_class is set)
  ddpg_nstep: {algo: ddpg, params: {n_steps: 15}}
  # reference policies, evaluated on the same episodes without training (one cell per scenario)
  zero: {policy: zero}
  random: {policy: random}
  lane_keeper: {policy: lane_keeper}
  lattice: {policy: lattice}

scenarios: [irp-obstacles-v0, irp-traffic-v0, irp-lane-change-v0, irp-overtake-v0]
seeds: [0, 1, 2, 3, 4]

# the zoo configs' budget: 3e4 steps of 0.2 s (1.7 driving hours), where validation success against steps levels
# off at the defaults; a run of any method takes 3-11 min on one core (docs/algorithm.md, "Policy period, networks
# and budget")
budget: {n_timesteps: 30000}

# the test protocol (docs/usage.md, "Experiment protocol"): 200 episodes, episode i reset with seed 10000 + i
evaluation: {episodes: 200, seed: 10000}

# the seed-0 models of IRP+UP and Baseline 2 per scenario, for sb3_irp.evaluate, enjoy and the quickstart
models: {methods: [irp_up, ddpg], seed: 0, folder: ../results/models}
