"""Navigation on the learned map: plans over the memory's places, region behaviours and the
closed-loop controller (docs/navigation.md)."""

from topomem.nav.behaviours import Behaviour, BehaviourTable
from topomem.nav.controller import Controller
from topomem.nav.planner import DEFAULT_UNDRIVEN_PENALTY, Plan, parse_goal, place_graph, plan, playback

__all__ = ["Plan", "plan", "parse_goal", "place_graph", "playback", "DEFAULT_UNDRIVEN_PENALTY",
           "Behaviour", "BehaviourTable", "Controller"]
