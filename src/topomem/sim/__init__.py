"""Simulated worlds, motion and sensors."""

from topomem.sim.building import build_building, building_tour
from topomem.sim.motion import GridPlanner, apply_alignment, read_places_lst, tour, wall_follow, wander
from topomem.sim.office import build_office
from topomem.sim.robot import Robot
from topomem.sim.sensors import CAMERA_MODES, CONDITIONS, Camera, Laser, Odometry, cast_rays
from topomem.sim.world import Room, World, load_ros_map

__all__ = ["World", "Room", "load_ros_map", "build_office", "build_building", "building_tour", "CAMERA_MODES", "Camera", "Laser", "Odometry", "cast_rays",
           "CONDITIONS", "GridPlanner", "Robot", "tour", "wall_follow", "wander", "read_places_lst", "apply_alignment"]
