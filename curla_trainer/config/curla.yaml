# CuRLA-ROS graph parameters: the one file `curla train` and ros_ws's launch file both read.
# Each top-level key is a node name; values under ros__parameters are that node's
# parameters (defaults come from the cores' dataclasses; only the paper-relevant ones and
# those the launcher fills in are listed). `curla train` writes the resolved copy of this
# file to runs/NAME/params.yaml and starts every node with --params-file on it.
curla_sim:
  ros__parameters:
    # track: set once, in curla_trainer below (the trainer needs the lap length too);
    # `curla train` gives the sim the trainer's (launch.resolve). Run by hand, the sim
    # takes its own default, curla_sim.track.DEFAULT_TRACK.
    control_period: 0.05    # s per control step (20 Hz)
    substeps: 5             # physics substeps per control step
    camera_width: 160       # the paper: 160x80 RGB
    camera_height: 80
    max_traffic: 30
    mode: lockstep          # lockstep | free_run
curla_encoder:
  ros__parameters:
    target: segmentation    # shipped VAE: segmentation (the reference code's target) or rgb (paper)
    weights: ''             # '' = the shipped weights of `target`
    threads: 1
    backend: onnxruntime    # onnxruntime (the faster: bench/README.md) | torch
curla_agent:
  ros__parameters:
    mode: train
    checkpoint_dir: ''      # filled in by `curla train`: runs/NAME/checkpoints
    tensorboard_dir: ''     # filled in by `curla train`: runs/NAME/tb/agent
    load_on_start: false    # true on `curla train --resume`
    policy_file: ''         # a trained policy to act with (`curla drive`); '' = learn
    # seed: the trainer's seed (`curla train --seed`) unless set here
curla_trainer:
  ros__parameters:
    agent: curla            # sca | onefold | curla
    track: highway          # the one `curla train` uses for both nodes
    train_episodes: 3500    # paper protocol
    switch_episode: 1500
    eval_every: 10
    eval_episodes: 1        # evaluation episodes per round
    total_steps: 0          # > 0: a budget of environment steps instead of train_episodes
    switch_step: 0          # with total_steps: switch here (0 = switch_fraction of the budget)
    switch_fraction: 0.42857142857142855  # 1500/3500, the paper's switch point
    eval_every_steps: 0     # > 0: evaluate every this many training steps, not episodes
    laps: 3.0               # laps that end an episode (paper: 3)
    traffic: 20             # cars in the traffic stage
    traffic_share: 1.0      # share of its training episodes with them (the rest: empty road)
    seed: 0
    switch_mode: fixed      # fixed | gated (beyond the paper)
    start_policy: checkpoint  # checkpoint (reference: last 50 m reached) | lap_start
    max_episode_steps: 0    # 0 = no step cap (3 laps end an episode)
    end_on_collision: false # true: a collision ends a training episode (not in the paper)
    checkpoint_every: 10
    stall_timeout_s: 10.0
    run_dir: ''             # filled in by `curla train`
    bag_dir: ''             # filled in by `curla train` (the recorder's too): bags/NAME
    resume: false
curla_recorder:
  ros__parameters:
    # The bag recorder, a process of its own: `curla train` starts it when the run has a bag.
    camera_every_train: 10  # bag keeps every Nth camera frame in training (0 = none)
    camera_every_eval: 1
    bag_dir: ''             # filled in by `curla train`: bags/NAME ('' = no recorder)
