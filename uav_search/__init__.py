"""The `uav-search` command line: one entry point that fronts every part.

Each part registers its own subcommands from a `commands` module that imports
nothing heavy at import time, so `uav-search agent` runs on a Pi that has
neither numba nor the planner installed.
"""
