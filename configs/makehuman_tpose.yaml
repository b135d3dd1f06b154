# T-pose for the built-in `makehuman` body.
#
# The MakeHuman body rests in an A-pose: upper arms about 48 degrees below the horizontal and
# forearms bent forward. This spec turns both arms straight out to the sides, the reference pose
# most game engines and retargeting tools expect:
#
#   posecli pose makehuman configs/makehuman_tpose.yaml -o tpose.obj
#
# How the numbers were found: each rotation is the smallest one that turns the bone's rest
# direction (from its joint to the next joint down the chain, on the neutral body) onto the
# horizontal +X (left arm) or -X (right arm) axis. The forearm's rotation is relative to the
# upper arm's (a child turns with its parent), so it is expressed in the already rotated frame.
# Other shapes (`shape:` below) change the arm's rest direction by a degree or two at most.
#
# Conventions: the body faces +Z, +Y is up, the person's left is +X. A joint's rotation turns
# everything below it in the tree about the joint. Joints not listed stay at rest.

model: makehuman          # informational: pose it with the built-in MakeHuman body
degrees: true             # every angle below is in degrees

pose:
  # A bare 3-list is an axis-angle vector: its direction is the axis, its length the angle.
  # [0, 0.2, 48.2] is ~48 degrees about +Z: it lifts the left arm up and out to the horizontal.
  upperarm_l: [0, 0.2, 48.2]
  upperarm_r: [0, -0.2, -48.2]      # the mirror image: about -Z for the right arm
  # The forearms point forward and down at rest; these straighten them along the arm's line.
  lowerarm_l: [32.1, 28.6, -2.2]
  lowerarm_r: [32.1, -28.6, 2.2]
