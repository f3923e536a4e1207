curla_agent:
  ros__parameters:
    action_distribution: linear
    action_high:
    - 1.0
    - 1.0
    - 1.0
    action_low:
    - -1.0
    - 0.0
    - -0.5
    anchor_coef: 1.0
    bound_coef: 0.5
    checkpoint_dir: /work/main/runs/screens/sb3clip_ema_stack2_bound05_brake3_anchor1_range_long-s1/checkpoints
    eval_ema: 0.99
    load_on_start: true
    max_grad_norm: 0.5
    mode: train
    obs_stack: 2
    policy_file: ''
    range_sensor: true
    seed: 1
    tensorboard_dir: /work/main/runs/screens/sb3clip_ema_stack2_bound05_brake3_anchor1_range_long-s1/tb/agent
    weight_init: orthogonal
curla_encoder:
  ros__parameters:
    backend: onnxruntime
    target: segmentation
    threads: 1
    weights: ''
curla_recorder:
  ros__parameters:
    bag_continue: false
    bag_dir: ''
    camera_every_eval: 1
    camera_every_train: 10
curla_sim:
  ros__parameters:
    camera_height: 80
    camera_width: 160
    control_period: 0.05
    max_traffic: 30
    mode: lockstep
    substeps: 5
    track: highway
    use_brake: true
curla_trainer:
  ros__parameters:
    agent: curla
    bag_dir: ''
    checkpoint_every: 10
    end_on_collision: true
    eval_episodes: 1
    eval_every: 10
    eval_every_steps: 15000
    laps: 3.0
    max_episode_steps: 0
    resume: true
    run_dir: /work/main/runs/screens/sb3clip_ema_stack2_bound05_brake3_anchor1_range_long-s1
    seed: 1
    stall_timeout_s: 10.0
    start_policy: checkpoint
    switch_episode: 1500
    switch_fraction: 0.42857142857142855
    switch_mode: fixed
    switch_step: 150000
    total_steps: 350000
    track: highway
    traffic: 20
    traffic_share: 1.0
    train_episodes: 3500
