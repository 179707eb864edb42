"""Navigation on the learned map: plans over the memory's places (docs/navigation.md)."""

from .planner import DEFAULT_UNDRIVEN_PENALTY, Plan, parse_goal, place_graph, plan, playback

__all__ = ["Plan", "plan", "parse_goal", "place_graph", "playback", "DEFAULT_UNDRIVEN_PENALTY"]
