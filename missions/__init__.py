"""The built-in scenarios, installed as `planner.missions` (package data, read with importlib.resources).

Each ``NAME.toml`` here is a scenario `planner solve --scenario NAME` finds by name.
"""
