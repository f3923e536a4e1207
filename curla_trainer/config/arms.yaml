# `curla study run --arm NAME`: the study's arms. Each arm overrides the ros__parameters of
# curla.yaml's curla_agent and curla_trainer sections for all three agents; the protocol
# itself (agent, seed, step budget, switch point, evaluation cadence and actions, track,
# traffic, episode step cap) is the study's and cannot be overridden here.
paper: {}                 # the paper's settings: curla.yaml as it is
# tuned:                  # example (not run yet)
#   curla_agent:
#     initial_std: 1.0
#   curla_trainer:
#     reward_json: '{"high_form": "code"}'
