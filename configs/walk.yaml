# A two-second walk cycle as keyframes, for models with SMPL's joint names (SMPL, `tiny`).
#   posecli pose tiny configs/walk.yaml -o 'walk/frame_{frame:04d}.obj'   # one mesh per frame
#   posecli pose tiny configs/walk.yaml -o walk.glb                       # one animated rig
# Frames fall at t = k / fps up to the last key. Every joint is its own track: keyed only where a
# keyframe names it, slerped between its own keys, held before its first and after its last key.
fps: 30
interpolation: slerp        # slerp for rotations, linear for translation and shape; or step
degrees: true
pose:                       # joints no keyframe names keep this pose: arms down from the T-pose
  left_shoulder: {euler: [0, 0, -65], order: XYZ}
  right_shoulder: {euler: [0, 0, 65], order: XYZ}
keyframes:                  # transl: forward 0.6 m per second; the hips rise and fall so that
                            # the lowest sole stays on the floor (y = 0) through the cycle
  - time: 0.0
    transl: [0, -0.054, 0]  # legs apart: the hips are lowest
    pose: {left_hip: [-25, 0, 0], right_hip: [20, 0, 0], left_knee: [5, 0, 0],
           right_knee: [30, 0, 0], spine3: [0, 8, 0]}
  - {time: 0.25, transl: [0, 0.005, 0.15]}
  - time: 0.5
    transl: [0, 0.009, 0.3]  # passing: one leg straight under the body, the hips highest
    pose: {left_hip: [0, 0, 0], right_hip: [0, 0, 0], left_knee: [30, 0, 0],
           right_knee: [5, 0, 0], spine3: [0, 0, 0]}
  - {time: 0.75, transl: [0, -0.017, 0.45]}
  - time: 1.0
    transl: [0, -0.053, 0.6]
    pose: {left_hip: [20, 0, 0], right_hip: [-25, 0, 0], left_knee: [30, 0, 0],
           right_knee: [5, 0, 0], spine3: [0, -8, 0]}
  - {time: 1.25, transl: [0, 0.005, 0.75]}
  - time: 1.5
    transl: [0, 0.009, 0.9]
    pose: {left_hip: [0, 0, 0], right_hip: [0, 0, 0], left_knee: [5, 0, 0],
           right_knee: [30, 0, 0], spine3: [0, 0, 0]}
  - {time: 1.75, transl: [0, -0.017, 1.05]}
  - time: 2.0
    transl: [0, -0.054, 1.2]  # 1.2 m forward over the cycle
    pose: {left_hip: [-25, 0, 0], right_hip: [20, 0, 0], left_knee: [5, 0, 0],
           right_knee: [30, 0, 0], spine3: [0, 8, 0]}
