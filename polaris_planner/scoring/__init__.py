"""Scoring candidate ego futures the way nuPlan's closed-loop score would, and choosing one.

Plain numpy + shapely: the devkit adapter (`polaris_planner.nuplan...polaris_hybrid_planner`) only
simulates the controller and fetches the drivable area.
"""
