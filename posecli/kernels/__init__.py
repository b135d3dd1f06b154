"""Pure array kernels, batch dimensions first, no I/O: rotations, kinematics, blend shapes,
skinning, the fast forward pass, geometry and changes of up axis."""
