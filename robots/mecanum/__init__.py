"""The mecanum robot: MJCF builder with fidelity levels, kinematics and controller parameters.

Not built yet; see the issue on the mecanum robot and room scenes.
"""
