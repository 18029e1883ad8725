# The live view's demo on one machine: `litmap sim --live` sends the simulated Puck Hi-Res to
# 127.0.0.1:2368 and `litmap record --rig docs/live-demo.rig.yaml --out DIR --live-view` records it with
# four test-pattern cameras (the simulator sends no camera frames over the network).
lidar: {model: Puck Hi-Res, rpm: 600, return_mode: strongest, data_port: 2368, position_port: 8308,
        bind_address: 127.0.0.1}
cameras:
  - {name: cam_front, source: "testpattern:cam_front", width: 1280, height: 720, fps: 30}
  - {name: cam_left, source: "testpattern:cam_left", width: 1280, height: 720, fps: 30}
  - {name: cam_back, source: "testpattern:cam_back", width: 1280, height: 720, fps: 30}
  - {name: cam_right, source: "testpattern:cam_right", width: 1280, height: 720, fps: 30}
