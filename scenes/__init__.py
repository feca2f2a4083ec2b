"""MuJoCo room scenes generated from grid maps (`sigma.grid` maps in, MjSpec scenes out).

Never imports the planner (`sigma.policy`, `sigma.train`).
"""

from .room import SceneInfo, build_room_scene, merge_rectangles, robot_color, robot_prefix

__all__ = ["SceneInfo", "build_room_scene", "merge_rectangles", "robot_color", "robot_prefix"]
