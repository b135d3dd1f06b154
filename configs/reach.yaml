# Inverse kinematics on the built-in `tiny` body: reach forward with the left hand and lift the
# right foot, solving for the joint rotations that put the targets where they are written.
#
#   posecli pose tiny configs/reach.yaml -o reach.obj --save-spec solved.yaml
#
# The report on stderr gives each target's remaining error; solved.yaml is the plain pose spec
# of the solution. Targets are in metres in the world frame (+Y up, the body faces +Z, its left
# is +X). These were made by posing `tiny` by hand and reading off the positions, so all of
# them can be reached at once.
ik:
  solver: lm                 # lm (Levenberg-Marquardt, default) or ccd
  targets:
    left_wrist: [0.247, 1.492, 0.444]              # a joint, by name
    right_ankle: {position: [-0.1, 0.134, 0.092], weight: 2.0}
    fingertip: {vertex: 963, position: [0.2, 1.526, 0.618]}  # tiny's left fingertip
  fixed: [pelvis]            # joints that may not rotate
  limits: human              # knees and elbows bend one way
  max_iterations: 100
  tolerance: 1.0e-3          # metres
pose:                        # the starting pose (the solver is regularised towards it)
  left_elbow: [0, -0.5, 0]
