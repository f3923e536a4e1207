# `curla study run --arm NAME`: the study's arms. Each arm may name a PPO preset of ppo.yaml
# (`ppo: NAME`, applied first) and override the ros__parameters of curla.yaml's curla_sim,
# curla_agent and curla_trainer sections, for all three agents; the protocol
# itself (agent, seed, step budget, switch point, evaluation cadence and actions, track,
# traffic, episode step cap) is the study's and cannot be overridden here.
paper: {}                 # the paper's settings: curla.yaml as it is
tuned:
  # The learning work's PPO as the study ran it (the `tuned` preset of the ninth session;
  # the preset has gained eval_ema, obs_stack and anchor_coef since, and bound_coef 0.5 for
  # 0.1, which the study's runs did not have).
  curla_agent: {action_distribution: linear, weight_init: orthogonal, bound_coef: 0.1,
                max_grad_norm: 0.5}
