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
    # Image encoder: auto (the fastest installed one that matches torch fp32 at start-up;
    # torch on CUDA), torch, onnxruntime, openvino or triton (a server encodes: triton_*).
    backend: auto
    # auto (the fastest this CPU runs natively whose decisions on the recognizers match
    # torch fp32 at start-up), fp32, fp16 (torch on CUDA), bf16 (torch, openvino) or int8
    # (onnxruntime).
    precision: auto
    # A bag or image folder from this camera for that start-up check ("": rendered scenes).
    parity_frames: ""
    # 0: half the cores, at least 1 (the rest stay free for navigation).
    threads: 0
    encoder_cache_dir: ""
    # A torch-free bundle from `clip-state export --bundle DIR --recognizers ...` ("": none).
    encoder_bundle: ""
    triton_url: http://127.0.0.1:8000
    triton_model: clip_state
    triton_model_version: ""
    triton_timeout_s: 2.0
    triton_ca_file: ""
    max_rate_hz: 0.0
    # An unchanged frame (32x24 grey thumbnail within this mean grey level of the last
    # embedded one) reuses its embedding, for at most reuse_max_age_s (0: off / no limit).
    reuse_threshold: 0.4
    reuse_max_age_s: 10.0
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
