# Nominal camera of Sect. 4.2: 0.48 m above the plate centre looking down, 320x240 at 120 Hz.
# Schema: ballplate_vision/camera_model.py. Replace with the output of calibrate for a real camera.
/**:
  ros__parameters:
    camera:
      width: 320
      height: 240
      fx: 320.0
      fy: 320.0
      cx: 159.5
      cy: 119.5
      distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
      rvec: [3.141592653589793, 0.0, 0.0]
      tvec: [0.0, 0.0, 0.48]
      frame_id: camera_optical
      rate_hz: 120.0
      plate_size: 0.3
      plate_surface_offset: 0.0
