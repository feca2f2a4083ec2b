"""MuJoCo room scenes generated from grid maps (`sigma.grid` maps in, MjSpec scenes out).

Not built yet; see the issue on the mecanum robot and room scenes.
"""
