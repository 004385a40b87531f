# Parameters of the state_recognizer node; `ros2 param describe /state_recognizer NAME`
# explains each. Read-only ones (model, device, topics, QoS) need a restart to change.
# Keyed /** so that it matches the node under any namespace or name.
/**:
  ros__parameters:
    # Relative input topic: the launch file's `image` argument remaps it onto the camera
    # (default /head_camera/rgb/image_raw); with ros2 run: --ros-args -r image:=/your/camera.
    image_topic: image
    # Several cameras in one node (batched): e.g. ["front:/front/image_raw", "/rear/image_raw"];
    # states then go to /state/<camera>/<name>. Empty: the one image_topic above.
    image_topics: []
    compressed: false
    image_reliability: best_available
    # Files and/or folders; relative paths are looked up in the working directory, then in
    # this package's share folder. The shipped vit_b32 files are unfitted placeholders: fit
    # them on your own labelled images (clip-state optimize) and list the results here.
    recognizers: [recognizers/vit_b32]
    model_name: ViT-B-32
    model_pretrained: openai
    model_checkpoint: ""
    model_config: ""
    device: auto
    precision: fp32
    max_rate_hz: 0.0
    state_prefix: /state
    publish_scores: true
    # Temporal stability (0 and 1: off, the paper's per-frame rule). Per recognizer, set
    # stability.<name>.hysteresis and stability.<name>.consecutive_frames.
    hysteresis: 0.0
    consecutive_frames: 1
    recognize_timeout_s: 5.0
    stale_input_s: 2.0
    # false: stay unconfigured until a lifecycle manager configures and activates the node.
    autostart: true
