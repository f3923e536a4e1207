# Learning screens (docs/results/learning.md): each arm overrides curla.yaml's agent and
# trainer sections; everything else is the shipped configuration. `bench/screen.py` runs an
# arm in-process over seeds and keeps its metrics under docs/results/learning/<arm>/.
default: {}
sb3param:
  # SB3's and CleanRL's parameterisation: an unbounded linear mean (the env gets clip(a)),
  # orthogonal init; the throttle starts near 0 instead of 0.5.
  curla_agent: {action_distribution: linear, weight_init: orthogonal}
beta:
  # A Beta policy on the action box (Chou et al. 2017): no mass outside it, so no clipping.
  curla_agent: {action_distribution: beta, weight_init: orthogonal}
sb3norm:
  # sb3param with observation normalisation (SB3's VecNormalize): the speed feature must
  # reach the throttle; sb3param parked from a standstill with a throttle blind to speed.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, normalize_obs: true}
betanorm:
  curla_agent: {action_distribution: beta, weight_init: orthogonal, normalize_obs: true}
sb3bound:
  # sb3param with the bound loss: a linear mean that leaves the box is pulled back, where
  # sb3param and sb3norm parked for good with the throttle mean below 0.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1}
sb3boundclip:
  # sb3bound with SB3's gradient clipping (max_grad_norm 0.5): sb3bound seed 0 parked at
  # 106k and fell to 0.27 laps at 135k after 3-lap evaluations; clipped steps may hold it.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5}
sb3boundstd:
  # sb3bound with half the initial sigma (0.2): the parked evaluations are the throttle's
  # dead zone (the car does not move below a throttle of about 0.1, measured) under
  # E[clip(a)] = 0.08 for a mean of -0.2 at sigma 0.4; with less noise to move the car in
  # training, the mean itself must reach the working throttle.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                initial_std: 0.2}
sb3clipanneal:
  # sb3boundclip with the learning rate annealed linearly to 0 over the 150k-step budget
  # (CleanRL's anneal_lr): sb3boundclip seeds 1 and 2 reached 3-lap evaluations at 79k and
  # 46k steps and fell to 1.28 laps and a parked car after them.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, lr_anneal_steps: 150000}
sb3clipanneal_w2:
  # sb3clipanneal with 2 rollout workers stepped round-robin (T = 128 each, an update on
  # 256 transitions): the same total steps as sb3clipanneal, for the learning check of
  # the parallel-workers issue (does N = 2 learn as well per step as N = 1?).
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, lr_anneal_steps: 150000}
  curla_trainer: {workers: 2}
sb3boundclip_traffic:
  # sb3boundclip's stage-1 policies (150k steps) trained on in stage 2 (20 cars, eq 9's
  # collision penalty) with a collision ending the training episode (`end_on_collision`):
  # `--continue-from sb3boundclip --total-steps 250000`. In traffic they drove 3 laps by
  # pushing through the cars, 258-280 collisions per km.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5}
  curla_trainer: {end_on_collision: true}
sb3clip_h1024:
  # sb3boundclip with an 8x longer horizon (1024 transitions an update, the same 3 epochs of
  # minibatches of 32, so the same gradient steps per transition): every seed of every arm
  # so far fell back after 3-lap evaluations; Table 2's 128-step rollouts change the policy
  # every 6 s of driving, on the gradient of a few hundred metres of road.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, horizon: 1024}
sb3clip_ema:
  # sb3boundclip evaluating with a moving average of the weights (eval_ema 0.99 per update:
  # about the last 100 updates, 13k steps): evaluations rise to 3 laps and fall back
  # within 15-30k steps in every arm so far; if that is noise of the last few updates
  # around a policy that drives, the average drives steadily.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99}
sb3clip_ema_traffic:
  # sb3clip_ema's stage-1 policies (150k steps) trained on in stage 2 as sb3boundclip_traffic
  # (20 cars, a collision ends the episode): `--continue-from sb3clip_ema --total-steps
  # 250000`. sb3boundclip_traffic reached near-clean 3-lap evaluations in traffic (14.9 and
  # 3.4 collisions/km) but its evaluations fell to 0.1-0.4 laps around them; the averaged
  # weights held sb3clip_ema's stage-1 evaluations.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_brake:
  # sb3clip_ema with a brake: the pedal's box is [-0.25, 1] and a negative pedal brakes
  # (a quarter of the full brake, about 2 m/s^2, IDM's comfortable deceleration). With the
  # throttle closed the ego slows at only 0.46 m/s^2, and it sees a car from about 25 m:
  # bench/traffic_bound.py's ideal follower then touches the platoon once a run, and the
  # stage-2 screens left the lane avoiding cars they could not slow down for.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, action_low: [-1.0, -0.25]}
sb3clip_ema_brake_traffic:
  # sb3clip_ema_brake's stage-1 policies on in traffic with a collision ending the episode,
  # as sb3clip_ema_traffic: `--continue-from sb3clip_ema_brake --total-steps 250000`.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, action_low: [-1.0, -0.25]}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_lapstart:
  # sb3clip_ema with every training episode from the lap start (`start_policy: lap_start`)
  # instead of the reference's last 50 m checkpoint reached. Evaluations that fall back end
  # at 0.26-0.33 laps, at the 60 m curve; after a failure there, checkpoint starts train that
  # curve from rest 0-50 m before it, while an evaluation comes into it at speed.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99}
  curla_trainer: {start_policy: lap_start}
sb3clip_ema_stack4:
  # sb3clip_ema with the last 4 observations as the policy input (`obs_stack: 4`, 0.15 s of
  # driving at 20 Hz, SB3's VecFrameStack default): one latent shows where the road is, not
  # how fast it is turning, and the commands of one step not the ones before; at 50-55 km/h
  # the 60 m curve still ended 24 of the last 60 training episodes of sb3clip_ema_lapstart
  # seed 0 while its evaluations drove 3 laps, and every arm's evaluations fall back.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 4}
sb3clip_ema_traffic_brake:
  # sb3clip_ema's stage-1 policies (no brake, 150k steps) given a brake for stage 2 only:
  # `--continue-from sb3clip_ema --total-steps 250000`, the pedal's box widened to
  # [-0.25, 1] (a linear-mean checkpoint loads into a wider box), 20 cars, a collision
  # ending the episode. A brake from the start cost stage 1 the lap (sb3clip_ema_brake);
  # without one, an ideal follower still touches the platoon 0.23 times a km
  # (bench/traffic_bound.py).
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, action_low: [-1.0, -0.25]}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_sde:
  # sb3clip_ema exploring with gSDE (`sde_sample_freq: 4`: the noise h(s) theta, theta drawn
  # every 4 steps, 0.2 s; rl-zoo's CarRacing setting), sigma 0.05 per entry so that a step's
  # spread starts near the preset's 0.4 (measured: the initial policy's last hidden layer has
  # |h|^2 = 70 on the lap's first 400 states, so 0.05 * sqrt(70) = 0.42). Every arm so far
  # trained with step-to-step white noise of 0.37-0.41 on the steering while its evaluations
  # fell from 3 laps: smooth noise explores lines through a curve instead of jitter, and its
  # spread can differ from straight to curve.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, sde_sample_freq: 4, initial_std: 0.05}
sb3clip_ema_traffic_mix:
  # sb3clip_ema_traffic with half of stage 2's training episodes on the empty road
  # (`traffic_share: 0.5`, every other one): `--continue-from sb3clip_ema --total-steps
  # 250000`. Three stage-2 arms trained among cars only lost stage 1's lane-keeping within
  # 30-60k steps (evaluations at 0.26-0.46 laps, off the lane at the 60 m curve and the
  # right curve after it, on the empty lap too); empty episodes keep the curves at speed in
  # every other rollout.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99}
  curla_trainer: {end_on_collision: true, traffic_share: 0.5}
sb3clip_ema_stack2:
  # sb3clip_ema with the last 2 observations as the policy input (`obs_stack: 2`, rl-zoo's
  # CarRacing setting): the stack of 4 held its evaluations in 1 of 3 seeds (the only seed
  # of any arm to meet the stability goal) but learned the 60 m curve 30-60k steps later
  # than the single observation; half the input may keep the first and lose the second.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2}
sb3clip_ema_traffic_calm:
  # Stage 2 with every lever at once against the lost lane-keeping: sb3clip_ema's stage-1
  # policies (`--continue-from sb3clip_ema --total-steps 250000`), a brake (as
  # sb3clip_ema_traffic_brake: the traffic goal's 0.2 collisions/km is below what a
  # follower without one reaches, bench/traffic_bound.py), half the episodes on the empty
  # road (as sb3clip_ema_traffic_mix, which lost it all the same from about 210k) and a
  # 5x smaller learning rate (2e-5) from the switch, so 100k steps of traffic move the
  # weights about as far as 20k did. If it holds the lap, the levers get taken apart.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, action_low: [-1.0, -0.25], lr: 2.0e-5}
  curla_trainer: {end_on_collision: true, traffic_share: 0.5}
sb3clip_ema_traffic_lowlr:
  # sb3clip_ema_traffic_calm's smaller learning rate alone (2e-5 from the switch; no brake,
  # every stage-2 episode in traffic): `--continue-from sb3clip_ema --total-steps 250000`.
  # calm held the lap through stage 2 where the mix alone (sb3clip_ema_traffic_mix) and
  # the brake alone (sb3clip_ema_traffic_brake) lost it: is it the step size?
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, lr: 2.0e-5}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_traffic_long:
  # Stage 2 from the tuned preset's stage-1 policies (`--continue-from sb3clip_ema_stack2
  # --total-steps 450000`): 300k steps among the 20 cars, three times the earlier stage-2
  # budgets, with the brake (the traffic goal needs one, bench/traffic_bound.py) and the
  # smaller step that held the lap in 2 of 5 seeds (lr 2e-5). Every stage-2 arm so far
  # ended 100k steps of traffic with 50 or so traffic episodes and nothing of traffic
  # learned; is it the amount of traffic experience?
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, action_low: [-1.0, -0.25],
                lr: 2.0e-5}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05:
  # The tuned preset (sb3clip_ema_stack2) with a 5x larger bound penalty: 2 of its 4 seeds
  # on the Zen 5 EPYC parked late (seed 0 from 125k steps, seed 3 at 150k: the throttle's
  # mean at or under the box's edge, the car never starting); a larger bound_coef holds
  # the mean inside the box harder. Run first on the seeds that parked.
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2}
sb3clip_ema_stack2_bound05_anchor1:
  # Stage 2 anchored to the stage-1 policy (`anchor_coef`: the loss adds KL(stage-1 policy
  # || policy) on the states visited): every stage-2 arm so far lost the lap (at the full
  # rate in 6 of 7 seeds; at 2e-5 it held 100k steps of traffic in 2 of 5, not 300k), so
  # the lane-keeping is held by a penalty instead of a small step, at the full rate 1e-4.
  # With the brake and a collision ending the episode, as the traffic goal needs.
  # `--continue-from sb3clip_ema_stack2_bound05 --total-steps 250000`.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, action_low: [-1.0, -0.25],
                anchor_coef: 1.0}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_anchor10:
  # sb3clip_ema_stack2_bound05_anchor1 with a 10x stronger anchor (10): the bandit test's
  # 20 all but froze the policy; somewhere between, the lap stays and traffic moves it.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, action_low: [-1.0, -0.25],
                anchor_coef: 10.0}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_traffic:
  # The control for the anchor arms without the brake: the tuned preset's stage-1 policies
  # (sb3clip_ema_stack2_bound05) into 100k steps of stage 2 at the full rate with a
  # collision ending the episode, nothing else changed. The brake arms anchored to them
  # (anchor1, anchor10, stopped at 198k and 219k) crawled: the stage-1 throttle mean sits
  # near 0 at low speed, so with a brake in the box about half its samples brake, and the
  # anchor holds that mean where it was (training episodes at 0.5-9 km/h, `stopped`).
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_anchor1_nobrake:
  # sb3clip_ema_stack2_bound05_traffic anchored to its stage-1 policy (anchor_coef 1):
  # does the anchor keep the lap that stage 2 at the full rate loses?
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, anchor_coef: 1.0}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_brake:
  # The tuned preset with the brake in the box from the first step (`use_brake`, throttle
  # down to -0.25), stage 1 from scratch: the brake arms that got it only at the switch
  # crawled, their stage-1 throttle mean near 0 at low speed making half the samples brake.
  # Here stage 1 learns the pedal's whole range; then stage 2 can be anchored to it.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, action_low: [-1.0, -0.25]}
sb3clip_ema_stack2_bound05_brake_anchor1:
  # sb3clip_ema_stack2_bound05_brake's stage-1 policies into 100k steps of stage 2 with a
  # collision ending the episode, anchored to them (anchor_coef 1).
  # `--continue-from sb3clip_ema_stack2_bound05_brake --total-steps 250000`.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, action_low: [-1.0, -0.25],
                anchor_coef: 1.0}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_brake3_anchor1:
  # A brake of its own, added at the switch: the tuned preset's stage-1 policies
  # (sb3clip_ema_stack2_bound05) get a third action, whose positive part brakes
  # (`Control.from_action`), its mean starting at -0.5 whatever the state (about 11 % of
  # samples brake a little; evaluation brakes by their average, 0.020), steer and
  # throttle as they were and anchored to stage 1 (anchor_coef 1 over those two). The
  # brake in the pedal's range (the earlier brake arms) made half the stage-1 samples at
  # low speed brake and the anchored runs crawled. 100k steps of stage 2, a collision
  # ending the episode. `--continue-from sb3clip_ema_stack2_bound05 --total-steps 250000`.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, anchor_coef: 1.0,
                action_low: [-1.0, 0.0, -0.5], action_high: [1.0, 1.0, 1.0]}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_brake3_anchor1_long:
  # sb3clip_ema_stack2_bound05_brake3_anchor1 for 150k more steps of stage 2, the same
  # settings (the anchor its checkpoint holds): with the lap kept, does more traffic lower
  # the collisions? `--continue-from sb3clip_ema_stack2_bound05_brake3_anchor1
  # --total-steps 400000`.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, anchor_coef: 1.0,
                action_low: [-1.0, 0.0, -0.5], action_high: [1.0, 1.0, 1.0]}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_anchor03_nobrake:
  # sb3clip_ema_stack2_bound05_anchor1_nobrake with a weaker anchor (0.3): anchor 1 kept the
  # lap in 3 of 3 seeds and learned nothing of the cars; does less of a pull leave room to?
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, anchor_coef: 0.3}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_brake3_anchor1_range:
  # sb3clip_ema_stack2_bound05_brake3_anchor1 with the range sensor (`range_sensor`: the
  # gap to the car ahead in the lane, to 60 m, and the closing speed, as two more
  # measurements). The stage-1 policy loads blind to them (zero input weights), so stage
  # 2 starts from the same driving; the brake of its own then has a cue the encoder gives
  # only from 20-30 m. `--continue-from sb3clip_ema_stack2_bound05 --total-steps 250000`.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, anchor_coef: 1.0,
                action_low: [-1.0, 0.0, -0.5], action_high: [1.0, 1.0, 1.0],
                range_sensor: true}
  curla_trainer: {end_on_collision: true}
sb3clip_ema_stack2_bound05_brake3_anchor1_range_long:
  # sb3clip_ema_stack2_bound05_brake3_anchor1_range for 100k more steps of stage 2, the same
  # settings: the brake of its own without the sensor did not lower its collisions over
  # 250k steps of traffic (brake3_anchor1_long); does it with the sensor?
  # `--continue-from sb3clip_ema_stack2_bound05_brake3_anchor1_range --total-steps 350000`.
  curla_sim: {use_brake: true}
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.5,
                max_grad_norm: 0.5, eval_ema: 0.99, obs_stack: 2, anchor_coef: 1.0,
                action_low: [-1.0, 0.0, -0.5], action_high: [1.0, 1.0, 1.0],
                range_sensor: true}
  curla_trainer: {end_on_collision: true}
