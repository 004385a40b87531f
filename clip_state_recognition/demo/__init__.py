"""``make demo`` (``python -m clip_state_recognition.demo``): fit recognizers and view gates on
lap 1 of the demo patrol bag, replay lap 2 through the colcon-built node over DDS and score it."""
