# A wave with the left arm, for models with SMPL's joint names (SMPL, SMPL+H, SMPL-X, `tiny`).
#   posecli pose tiny configs/wave.yaml -o wave.obj
# Axes: +Y up, the body faces +Z, its left side is +X. Rotations are relative to the parent joint.
degrees: true               # bare [x, y, z] lists below are axis-angle in degrees
pose:
  left_shoulder: {euler: [0, 0, 75], order: XYZ}   # raise the upper arm (about +Z takes +X to +Y)
  left_elbow: {euler: [0, -20, 60], order: XYZ}     # forearm up and a little forward
  left_wrist: [0, 0, -15]                          # a relaxed hand
  neck: {quat_wxyz: [0.9962, 0, 0.0872, 0]}        # glance towards the hand (10 degrees about Y)
  spine3: [0, 0, -5]
