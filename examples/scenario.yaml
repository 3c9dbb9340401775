# A scenario: everything a station and an assembly are built from, as one typed tree
# (ccb.diagrams.scenario.Scenario, loaded with Drake's yaml_load_typed). Keys left out keep
# their defaults; `python -c "from pydrake.common.yaml import yaml_dump_typed;
# from ccb.diagrams.scenario import Scenario; print(yaml_dump_typed(Scenario()))"` prints them all.
#   ccb station --scenario examples/scenario.yaml --record station.html
#   ccb assemble stool --scenario examples/scenario.yaml --trials 2
#   ccb estimate insert --furniture stool --scenario examples/scenario.yaml --walkouts 20
seed: 3
furniture: stool
robot: baxter                    # a shipped robot (baxter, panda) or a description YAML
arm: right                       # the arm that works; its workspace places the parts
plant_config:
  time_step: 0.002               # [s] the station's plant step: 25 per controller update
placement:                       # overrides the arm's workspace placement, key by key
  clearance: 0.03                # [m] kept free between the parts' footprints
composer:                        # how every composition runs
  period: 0.05                   # [s] the controllers' update period
  formula: task_priority         # or projection, the paper's plain form
  window: 20                     # [updates] without progress before bad progress
supervisor:                      # how the plan is executed
  retry: next                    # after a failed connect: the next-best composition
  max_connect_attempts: 3
  move_timeout: 8.0              # [s] a move not converged by then has failed
walkout:                         # how the estimates' walkouts sample and step
  time_step: 0.05                # [s] the walkout plant's step (--time-step overrides it)
  sample_tries: 1000             # draws for one collision-free configuration
  ready_distance: [0.05, 0.07]   # [m] ready starts: the site this far above its goal
