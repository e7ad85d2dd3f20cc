# rl_zoo3 hyperparameters of `--algo ddpg_control`: baseline 1 (SB3 DDPG, control-command action).
# One section per scenario (gymnasium id).
# Read by `python -m sb3_irp.train --algo ddpg_control --env <id>` (default -conf; any cwd).
#
# Fairness: the five files ddpg_control.yml, ddpg.yml, rp.yml, irp.yml, irp_up.yml hold the same values
# for every shared key (tests/test_zoo.py checks it). They differ only where the paper varies the
# method: the env's action type (control for baseline 1, trajectory goal otherwise), the prediction
# (none / RP / IRP: the algorithm class, see sb3_irp/zoo/algos.py) and uncertainty propagation (the
# IRP class's `uncertainty` and the env's `uncertainty` config, which inflates l, w in the observation).
# `horizon` exists only for the three reward-prediction methods (plain DDPG has no prediction).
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
  env_kwargs:
    config:
      # a decision every 0.2 s (the paper: 0.1 s): the same success as 10 Hz at the same driving time for
      # 63 % of the cost (RP, 3 validation seeds; docs/algorithm.md, "Policy period, networks and budget");
      # the env's 3-s predictions in 15 steps of 0.2 s
      policy_frequency: 5
      prediction_steps: 15
      # baseline 1: [acceleration, steering] held for one policy step (0.2 s at 5 Hz, like every method's
      # decision; the paper's 0.1 s: --env-kwargs "config:dict(policy_frequency=10,prediction_steps=30)")
      action: control
      # no uncertainty propagation: plain l, w (the env's noise is on for every method)
      uncertainty: false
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
