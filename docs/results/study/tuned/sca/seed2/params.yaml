curla_sim:
  ros__parameters:
    control_period: 0.05
    substeps: 5
    camera_width: 160
    camera_height: 80
    max_traffic: 30
    mode: lockstep
    track: highway
curla_encoder:
  ros__parameters:
    target: segmentation
    weights: ''
    threads: 1
    backend: onnxruntime
curla_agent:
  ros__parameters:
    mode: train
    checkpoint_dir: /work/main/runs/study-tuned-sca-s2/checkpoints
    tensorboard_dir: /work/main/runs/study-tuned-sca-s2/tb/agent
    load_on_start: false
    policy_file: ''
    action_distribution: linear
    weight_init: orthogonal
    bound_coef: 0.1
    max_grad_norm: 0.5
    seed: 2
curla_trainer:
  ros__parameters:
    agent: sca
    track: highway
    train_episodes: 3500
    switch_episode: 1500
    eval_every: 10
    eval_episodes: 1
    total_steps: 100000
    switch_step: 0
    switch_fraction: 0.42857142857142855
    eval_every_steps: 0
    laps: 3.0
    traffic: 20
    seed: 2
    switch_mode: fixed
    start_policy: checkpoint
    max_episode_steps: 0
    end_on_collision: false
    checkpoint_every: 10
    stall_timeout_s: 10.0
    run_dir: /work/main/runs/study-tuned-sca-s2
    bag_dir: ''
    resume: false
    eval_actions:
    - mean
    - expected
    evaluate_episodes: 0
curla_recorder:
  ros__parameters:
    camera_every_train: 10
    camera_every_eval: 1
    bag_dir: ''
    bag_continue: false
