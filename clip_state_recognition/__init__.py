"""CLIP-based binary state recognition with prompt weights found by black-box optimisation.

The package's core (everything outside :mod:`clip_state_recognition.ros`) imports no ROS:
embedding, image decoding, recognizer files, the method and the optimisers can be used
and tested on a machine without ROS 2.
"""

__version__ = "0.1.0"
