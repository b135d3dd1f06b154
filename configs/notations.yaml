# Every way a pose spec can write a rotation, on SMPL joint names. Each is relative to the
# joint's parent, right-handed, acting on column vectors.
betas: [0.5, -1.0]          # shape coefficients; fewer than the model has are zero-padded
transl: [0.0, 0.01, 0.0]    # metres, added last (here: the bent knee's foot on y = 0)
degrees: false              # default unit of this file's angles (per rotation: `degrees: true`)
pose:
  pelvis: [0.0, 0.3, 0.0]                                  # bare list: axis-angle, radians
  right_knee: {axis_angle: [0.4, 0, 0]}                    # the same, spelled out
  left_elbow: {euler: [0, -90, 0], order: XYZ, degrees: true}
  #   order: upper case = intrinsic (R = Rx Ry Rz), lower case = extrinsic; angles in letter order
  neck: {quat_wxyz: [0.995, 0.0998, 0, 0]}                 # Hamilton quaternion, scalar first
  left_knee: {quat_xyzw: [0.0998, 0, 0, 0.995]}            # ... or scalar last (never bare `quat`)
  head: {matrix: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}        # a 3x3 rotation matrix, rows first
