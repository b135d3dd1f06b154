# A friendly wave with the left hand, for the built-in `makehuman` body.
#
#   posecli pose makehuman configs/makehuman_wave.yaml -o wave.obj
#
# Conventions: the body faces +Z, +Y is up, the person's left is +X. A joint's rotation is
# expressed in the parent's frame, which at rest is aligned with the world axes; it turns
# everything below the joint (the upper arm turns the forearm and the hand with it). Joints not
# listed stay at rest (the A-pose).

model: makehuman          # informational
degrees: true             # all angles in degrees

# Shape parameters by name (see posecli/data/MAKEHUMAN.md for each one's range and units).
# Unnamed parameters stay 0, the neutral adult. Here: a little more masculine (which adds
# about 2 cm of stature) and 3.6 cm taller still.
shape:
  gender: 0.3
  height: 0.05

pose:
  # Left upper arm up to about 30 degrees above the horizontal, a little forward.
  # Axis-angle: mostly about +Z (raising a left arm), with a small twist about -X and -Y.
  upperarm_l: [-12, -10, 75]
  # Forearm up, palm towards the viewer: elbow bent about 74 degrees.
  lowerarm_l: [-53, 49, 12]
  # The hand tips outwards, mid-wave. Euler angles need their order: intrinsic X, then Y, then Z.
  hand_l: {euler: [0, 0, -15], order: XYZ}
  # The right arm hangs closer to the body than in the A-pose, elbow slightly bent.
  upperarm_r: [-2, 2, 30]
  lowerarm_r: [38, -12, 1]
  # Head tilted towards the waving hand and turned a little to the left.
  head: {euler: [0, 10, 6], order: XYZ}
