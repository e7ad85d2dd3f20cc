# rl_zoo3 hyperparameters of `--algo rp`: RP (sb3_irp.IRP, prediction='rp').
# One section per scenario (gymnasium id).
# Read by `python -m sb3_irp.train --algo rp --env <id>` (default -conf; any cwd).
#
# Fairness: the five files ddpg_control.yml, ddpg.yml, rp.yml, irp.yml, irp_up.yml hold the same values
# for every shared key (tests/test_zoo.py checks it). They differ only where the paper varies the
# method: the env's action type (control for baseline 1, trajectory goal otherwise), the prediction
# (none / RP / IRP: the algorithm class, see sb3_irp/zoo/algos.py) and uncertainty propagation (the
# IRP class's `uncertainty` and the env's `uncertainty` config, which inflates l, w in the observation).
# `horizon` and `clip_bootstrap` exist only for the three reward-prediction methods (plain DDPG has no
# prediction).
# The paper gives no hyperparameters besides DDPG itself; the values below are explained inline.

# scenario 1: lane following with static obstacles
irp-obstacles-v0: &defaults
  # budget: 3e4 environment steps at 5 Hz (1.7 driving hours; the paper: 2e5 steps of 0.1 s, 5.6 h) per scenario
  # and seed, the same for all methods (the x axis of the paper's curves): where validation success against steps
  # levels off at these defaults (checkpoints on the validation episodes). RP is at its level from 1e4 steps; IRP+UP
  # trained to 6e4 gained +1.7 points mean over the scenarios against its own 3e4-step checkpoints (2 seeds; two
  # runs of one seed and budget differ by up to 6.7); Baseline 2 lost 5.4 (traffic -18.9). Every defaults-at-3e4
  # number of the method study is then the campaign's setting. A run takes 3-11 min at 3e4 steps (IRP+UP 20-24 min
  # at 6e4), two side by side on the 2 cores (results/validation/period/README.md, twelfth and thirteenth slices)
  n_timesteps: !!float 3e4
  policy: MlpPolicy
  # two hidden layers of 128 units (the DDPG paper's 400 and 300 cost 2-4x more per update and did not fit
  # the 30-min budget; the method study's runs used 128 x 128: results/validation/period); two critics
  # whose minimum is the bootstrap value (TD3's clipped double Q): with one critic the target diverged
  # in the learning checks (targets 1e3-1e7 above the largest possible return; docs/algorithm.md, "Two critics")
  policy_kwargs: "dict(net_arch=[128, 128], n_critics=2)"
  # one Adam learning rate for actor and critic (SB3 has one): 1e-3, the DDPG paper's critic rate, which the
  # learning checks of the small budgets used
  learning_rate: !!float 1e-3
  # the whole budget fits: no transition is ever overwritten, so no method is favoured by forgetting
  buffer_size: 60000
  batch_size: 128
  # 0.98 per 0.2-s step = 0.99 per 0.1-s step: the paper's discount per second (horizon ~10 s, about an episode)
  gamma: 0.98
  # SB3's default Polyak coefficient for DDPG/TD3
  tau: 0.005
  # 1000 random-policy steps (~15 episodes at 5 Hz) before the first gradient step
  learning_starts: 1000
  # one gradient step per env step (the DDPG paper's ratio)
  train_freq: 1
  gradient_steps: 1
  # exploration noise in the normalized [-1, 1] action space, correlated over ~1 s (Ornstein-Uhlenbeck,
  # stationary std 0.3, sb3_irp.noise): a goal re-planned every policy step averages i.i.d. offsets away, a
  # held offset is a manoeuvre the car drives. In the learning checks it made RP learn scenario 1 at the
  # default weights (4 of 4 seeds; 0 of 2 with i.i.d. noise; results/archive/investigation_log.md, section 8).
  # noise_tau is ours: rl_zoo3's plain ornstein-uhlenbeck is a random walk over an episode here
  noise_type: ornstein-uhlenbeck
  noise_std: 0.3
  noise_tau: 1.0
  # prediction horizon of RP/IRP/IRP+UP in seconds: the env's 3 s of predicted trajectories (15 steps)
  horizon: 3.0
  # clip the bootstrap value Q'(o_H') to [min_return, r_max / (1 - gamma)], the returns the reward pays (not in
  # the paper; IRP's default): two critics alone still let these model-based targets diverge
  # (results/archive/investigation_log.md, section 3). The baselines bootstrap at real next states with SB3's
  # DDPG, which has no such clip. -params clip_bootstrap:False gives the paper's target
  clip_bootstrap: true
  # counterfactual actions and the greedy bootstrap (not in the paper) stay off: on 5 validation seeds of scenario 1
  # (3e4 steps) RP reached 38.0 % mean success with both (30 / 97 / 63 / 0 / 0) against 28.7 % without
  # (43 / 60 / 0 / 40 / 0): better on 2 seeds, worse on 2, an interval that includes no change, for ~35 % more
  # training time (results/validation/period/README.md, second slice). -params counterfactual_actions:1
  # bootstrap_candidates:16 turns them on
  counterfactual_actions: 0
  bootstrap_candidates: 0
  # the search-guided actor (not in the paper; docs/algorithm.md, "The search-guided actor"): every actor update
  # also regresses pi(s) toward the best of pi(s) and 4 uniform goals as RP's target scores them (each goal held
  # for the 3-s horizon; guide_target: held), weighted by its gain over pi(s); the critic's target and the
  # deployed actor are the method's own. Mean validation success at 3e4 steps, guided against unguided on the
  # same seeds: scenario 1, RP 56.0 % against 28.7 (5 seeds), IRP 63.3
  # against 2.2, IRP+UP 43.3 against 24.4; scenario 2, RP 15.6 against 5.6, IRP+UP 8.9 against 2.2; scenario 3, RP
  # 35.6 against 24.4, IRP 33.3 against 12.2, IRP+UP 27.8 against 10.0 (3 seeds unless named); scenario 4, IRP+UP
  # 0 against 0 (the guided IRP 6.7),
  # for 1.3-1.7 times the training time, which the 3e4-step budget pays (results/validation/period/README.md,
  # sixth and seventh slices). -params guide_candidates:0 gives the paper's actor update
  guide_candidates: 4
  guide_target: held
  # the guide's candidates aim at lane centres (not in the paper; docs/algorithm.md, "The search-guided actor"):
  # d_target a lane centre of the road drawn at random, s_target at the constant-acceleration distance, T and the
  # end speed uniform, as the lattice planner lays out its grid; a uniform a_d almost never ends a plan in another
  # lane's centre, and passing a slow leader is a lane change at speed. Mean validation success at 3e4 steps, lane
  # centres against uniform candidates on the same seeds (3 seeds, 30 episodes; scenarios 1 / 2 / 3 / 4):
  # IRP+UP 94.4 / 94.4 / 83.3 / 86.7 against 94.4 / 85.6 / 77.8 / 86.7 (collisions 0-2.2 % with both);
  # IRP 97.8 / 95.6 / 80.0 / 90.0 against 95.6 / 90.0 / 80.0 / 92.2, with lane-change collisions 11.1 against
  # 2.2 %; RP 97.8 / 97.8 / 94.4 / 95.6 against 96.7 / 98.9 / 92.2 / 92.2.
  # Mean gains +3.6 / +1.4 / +1.4 points (IRP+UP / IRP / RP), every interval includes 0; no method loses on its mean
  # (results/validation/period/README.md, fifteenth and sixteenth slices). -params "guide_sampler:'uniform'" gives
  # uniform candidates
  guide_sampler: lanes
  # the bootstrap's floor (not in the paper; docs/algorithm.md, "The bootstrap floor"): the critic target's
  # bootstrap value Q'(o_H) is never taken below the value of driving on steadily from the horizon's end among
  # the predicted participants (sb3_irp.world.follow_value: behind the leader of the ego's lane, or back in the
  # target lane behind its leader or once past it). A pass pays only after the 3-s horizon, and a Q' learned
  # from a policy that follows does not know it. Mean validation success at 3e4 steps against the same
  # defaults without it (3 seeds each): IRP+UP 78.9 against 47.8 (scenario 1), 24.4 against
  # 8.9 (2), 33.3 against 28.9 (3), 56.7 against 0 (4), collisions on 4 24.4 against 6.7; RP 66.7 against
  # 15.6 on 2; IRP 52.2 against 20.0 on 2. On scenarios 1 / 3 / 4 (tenth slice): RP 85.6 / 42.2 / 48.9 against
  # 70.0 / 35.6 / not run, IRP 74.4 / 30.0 / 52.2 against 63.3 / 33.3 / 6.7. The free road's value
  # (bootstrap_floor: cruise) rated driving up behind a slow leader at speed like a pass: RP 5.6 on 2
  # (results/validation/period/README.md, ninth and tenth slices).
  # -params bootstrap_floor:'none' gives the paper's bootstrap
  bootstrap_floor: follow
  env_kwargs:
    config:
      # a decision every 0.2 s (the paper: 0.1 s): the same success as 10 Hz at the same driving time for
      # 63 % of the cost (RP, 3 validation seeds; docs/algorithm.md, "Policy period, networks and budget");
      # the env's 3-s predictions in 15 steps of 0.2 s
      policy_frequency: 5
      prediction_steps: 15
      # trajectory goal (T, d, s, s_dot), planned with Werling quintics
      action: goal
      # no uncertainty propagation: plain l, w (the env's noise is on for every method)
      uncertainty: false
      # the action-time safety filter (not in the paper; envs/safety.py, docs/algorithm.md, "The safety filter"):
      # a goal whose plan the world model's check (the env's predictions, IRP+UP's inflation where it is on)
      # predicts to collide, leave the road or miss the goal lane is replaced by the lattice's decision; the
      # learners store the executed goal. The same for every goal-action method (the fairness rule). Validation,
      # 3e4 steps, seeds 100-102, scenarios 1-4, trained and evaluated with it against the defaults without it:
      # IRP+UP 94.4 / 85.6 / 77.8 / 86.7 % against 78.9 / 24.4 / 33.3 / 56.7, collisions 0 / 1.1 / 0 / 0 against
      # 12.2 / 5.6 / 11.1 / 24.4; IRP 95.6 / 90.0 / 80.0 / 92.2 against 74.4 / 52.2 / 30.0 / 52.2; Baseline 2
      # 92.2 / 78.9 / 75.6 / 76.7 against 3.3 / 4.4 / 12.2 / 0.0, with 7.8-17.8 % collisions; RP 96.7 / 98.9 / 92.2 / 92.2
      # against 85.6 / 66.7 / 42.2 / 48.9 (results/validation/period/README.md, eleventh and twelfth slices). A policy
      # trained with it relies on it: IRP+UP's, IRP's and RP's models crash in 47-100 % of the episodes without it.
      # --env-kwargs "config:dict(safety_filter=False)" gives the
      # paper's stack
      safety_filter: true
  # the paper's curves: rolling means over the last 100 training episodes of reward per time step,
  # collision rate and success rate (rollout/*); --eval-freq adds the same from deterministic episodes
  callback:
    - sb3_irp.callbacks.EpisodeMetricsCallback:
        window: 100

# scenario 2: lane following with traffic: the same settings
irp-traffic-v0:
  <<: *defaults

# scenario 3: lane change with traffic: the same settings
irp-lane-change-v0:
  <<: *defaults

# scenario 4: overtaking parked cars with traffic: the same settings
irp-overtake-v0:
  <<: *defaults
