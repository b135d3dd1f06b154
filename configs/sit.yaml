# Sitting on a chair, for models with SMPL's joint names. Thighs forward, shins down.
degrees: true
transl: [0.0, -0.383, 0.0]  # metres: lower the body onto the seat, soles on the floor (y = 0)
pose:
  left_hip: [-90, 0, 5]     # about -X lifts the thigh forward (+Z)
  right_hip: [-90, 0, -5]
  left_knee: [90, 0, 0]     # about +X folds the shin back down
  right_knee: [90, 0, 0]
  spine1: [5, 0, 0]
  left_shoulder: {euler: [0, 0, -70], order: XYZ}   # arms down from the T-pose
  right_shoulder: {euler: [0, 0, 70], order: XYZ}
  left_elbow: {axis_angle: [0, -50, 0]}             # forearms forward onto the thighs
  right_elbow: {axis_angle: [0, 50, 0]}
