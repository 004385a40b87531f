"""CLIP-based binary state recognition with prompt weights found by black-box optimisation.

Everything outside :mod:`clip_state_recognition.ros` imports no ROS.
"""

__version__ = "0.1.0"
