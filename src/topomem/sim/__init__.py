"""Simulated worlds, motion and sensors."""

from .building import build_building, building_tour
from .motion import GridPlanner, apply_alignment, read_places_lst, tour, wall_follow, wander
from .office import build_office
from .robot import Robot
from .sensors import CAMERA_MODES, CONDITIONS, Camera, Laser, Odometry, cast_rays
from .world import Room, World, load_ros_map

__all__ = ["World", "Room", "load_ros_map", "build_office", "build_building", "building_tour", "CAMERA_MODES", "Camera", "Laser", "Odometry", "cast_rays",
           "CONDITIONS", "GridPlanner", "Robot", "tour", "wall_follow", "wander", "read_places_lst", "apply_alignment"]
