# `curla study run --arm NAME`: the study's arms. Each arm may name a PPO preset of ppo.yaml
# (`ppo: NAME`, applied first) and override the ros__parameters of curla.yaml's curla_agent
# and curla_trainer sections, for all three agents; the protocol
# itself (agent, seed, step budget, switch point, evaluation cadence and actions, track,
# traffic, episode step cap) is the study's and cannot be overridden here.
paper: {}                 # the paper's settings: curla.yaml as it is
tuned:                    # the learning work's PPO (`curla train --ppo tuned`)
  ppo: tuned
