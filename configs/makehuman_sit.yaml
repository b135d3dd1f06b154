# Sitting upright on a chair, hands resting on the thighs, for the built-in `makehuman` body.
#
#   posecli pose configs/makehuman_sit.yaml -o sit.obj
#
# The pose only bends joints, so the hips stay where they are standing (0.87 m above the floor
# for the neutral body) and the feet hang about 0.37 m above y = 0: the body sits on an
# invisible stool. To put the feet on the floor, translate the whole body down by 0.37 m
# (translation [0, -0.37, 0] in metres) where your pipeline supports it.
#
# Conventions: the body faces +Z, +Y is up, the person's left is +X. A joint's rotation is
# expressed in its parent's frame (aligned with the world axes at rest) and turns everything
# below the joint. A negative rotation about +X swings a leg forward (and an arm forward).

model: makehuman          # informational
degrees: true             # all angles in degrees

# A slightly heavier, older body (see posecli/data/MAKEHUMAN.md for the units).
shape:
  weight: 0.3
  age: 0.3                # 0.3 of the way from 25 to 90 years: about 45 years

pose:
  # Thighs forward to the horizontal (about 81 degrees about -X from the rest pose), knees a
  # little apart (the small Y and Z parts).
  thigh_l: [-81, -8, 6]
  thigh_r: [-81, 8, -6]
  # Shins back down to the vertical: the knee bends by about the same angle, about +X.
  calf_l: [76, 10, -9]
  calf_r: [76, -10, 9]
  # Upper arms down and forward along the body, forearms forward onto the thighs.
  upperarm_l: [-15, -13, -33]
  upperarm_r: [-15, 13, 33]
  lowerarm_l: [6, -18, 20]
  lowerarm_r: [6, 18, -20]
  # A slight forward lean of the middle of the back.
  spine_02: {euler: [8, 0, 0], order: XYZ}
