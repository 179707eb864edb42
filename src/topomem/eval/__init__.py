"""The evaluation harness: the paper's protocol and metrics, lifelong laps, the many-worlds bench, plots and recordings.

May import everything below the CLI (memory, model, slam, io, nav, sim); the library never imports eval except nav's figures.
"""
