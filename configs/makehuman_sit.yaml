# Sitting upright on a chair, hands resting on the thighs, for the built-in `makehuman` body.
#
#   posecli pose makehuman configs/makehuman_sit.yaml -o sit.obj
#
# Bending the legs alone leaves the hips where they are standing (0.87 m above the floor) and
# the feet in the air, so `transl` below lowers the whole body until the soles touch y = 0; the
# backs of the thighs then rest at about 0.42 m, an ordinary chair's seat height.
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

# Global translation in metres, added last (after posing): down by the feet's height above the
# floor in this pose with this shape.
transl: [0, -0.359, 0]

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
