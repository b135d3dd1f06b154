"""The baseline job done with the reference tools: load a model with `smplx`, pose it, export
with `trimesh`. Run by benchmarks/cli.py as a separate process, like `posecli pose`.

    python benchmarks/smplx_baseline.py MODEL.pkl POSE.npy OUT.obj
    python benchmarks/smplx_baseline.py MODEL.pkl POSES.npy 'out/frame_{frame:04d}.ply'
"""

import sys

import numpy as np
import smplx
import torch
import trimesh


def main(model_path: str, pose_path: str, template: str) -> None:
    poses = np.load(pose_path)  # (F, 72) axis-angle
    body = smplx.SMPL(model_path=model_path, num_betas=10)
    with torch.no_grad():
        out = body(global_orient=torch.tensor(poses[:, :3], dtype=torch.float32),
                   body_pose=torch.tensor(poses[:, 3:], dtype=torch.float32))
    vertices = out.vertices.numpy()
    for k, v in enumerate(vertices):
        mesh = trimesh.Trimesh(v, body.faces, process=False)
        mesh.export(template.format(frame=k) if "{" in template else template)


if __name__ == "__main__":
    main(*sys.argv[1:4])
