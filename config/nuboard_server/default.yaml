# @package _global_
# Where nuplan_run_nuboard serves nuBoard (polaris_planner.nuplan.planning.nuboard.server): on loopback
# only, since anyone who reaches the port can read the simulation results. To expose it, name both:
#   host=0.0.0.0 'allowed_websocket_origins=[myhost.example.com:5006]'
host: 127.0.0.1                  # address to bind; 0.0.0.0 = every IPv4 interface
allowed_websocket_origins: null  # host:port of pages allowed to connect; null = localhost / 127.0.0.1 on port_number
