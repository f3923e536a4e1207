# `curla train --ppo NAME` (and a study arm's `ppo: NAME`): overrides of curla.yaml's
# curla_agent parameters, for all three agents. docs/agent.md explains each option;
# docs/results/learning.md holds the screens behind each change (in-process, stage 1,
# 150k steps, 3 seeds each).
paper: {}                 # Table 2 and the reference code: curla.yaml as it is
tuned:
  # SB3's and CleanRL's parameterisation: an unbounded linear mean (the env gets clip(a))
  # and orthogonal init. Against SB3 on the same env it took our PPO past the 60 m curve
  # in 3 of 3 seeds (6.3k, 43.1k, 5.7k steps) where the default did in 1 of 2.
  action_distribution: linear
  weight_init: orthogonal
  # rl_games' bound loss: a mean outside the box is pulled back. Without it a throttle mean
  # below the clip parked the car for good (every episode from 79.9k steps on). 0.5, not
  # the first 0.1 (fifteenth session, 4 seeds): with 0.1 two of four seeds parked late (the
  # throttle mean at rest -0.195, so E[clip(a)] 0.079, under the 0.09 the car needs to
  # start); with 0.5 none of 6 did, and the final evaluation drove 3 laps at 52-58 km/h in
  # 5 of 6 (the empty-lap goal in 2 of 6, as in 2 of 4 with 0.1).
  bound_coef: 0.5
  # SB3's gradient clipping: with it the last checkpoint drove 3 laps on the empty lap in
  # 3 of 3 seeds (without it, 2 of 3).
  max_grad_norm: 0.5
  # Evaluation acts with a moving average of the weights (training unchanged): the last
  # checkpoints drove 3 laps on righty in 2 of 3 seeds (without: 0 of 3, 2.33 and 1.29 laps)
  # and 3 laps on every other track in 3 of 3; 16 of 30 evaluations at 3 laps (without: 13).
  eval_ema: 0.99
  # The policy's input is the episode's last 2 observations (fourteenth session, 3 seeds on
  # one CPU): the final evaluation drove 3 laps at >= 55 km/h with no evaluation below 2
  # laps after the first 3-lap one in 2 of 3 seeds (60.0 and 55.6 km/h); without it 0 of 3
  # (each fell to 1.27 laps once, or drove 52 km/h). The third seed parked late (26 km/h).
  obs_stack: 2
  # From the curriculum's switch on, the loss holds the policy near the one stage 1 ended
  # with (KL, sixteenth session, 3 seeds of this preset's stage 1 into 100k steps of
  # traffic at the full rate, a collision ending the episode): the last checkpoint drove
  # the empty training lap 3 laps in 3 of 3 seeds (58, 57, 54 km/h) where without it in 0
  # of 3 (1.29, 0.26, 1.28 laps), whose training episodes ended off the lane more and more.
  # Stage 1 is unchanged (there is no anchor before the switch).
  anchor_coef: 1.0
  # Not adopted: the learning rate annealed to 0 over the budget (`lr_anneal_steps`, screen
  # sb3clipanneal): the last checkpoint drove 3 laps in 2 of 3 seeds, the third fell back
  # to 0.26 laps after a 3-lap evaluation at 17k steps.
