// Evaluate a skinned, animated GLB with three.js on the CPU.
// Usage: node evaluate.mjs [--manual] FILE.glb OUT.f32 TIME...
// For each time (seconds) the first animation is sampled with an AnimationMixer, morph targets
// and skinning are applied to every vertex of the first SkinnedMesh, and the world positions are
// appended to OUT.f32 as little-endian float32 (T, V, 3). Prints JSON: {vertices, frames,
// influenceSets, morphTargets, path}. three.js skins with one set of four influences
// (JOINTS_0/WEIGHTS_0) only; when the file has more sets, or with --manual, the skinning sum runs
// here over every set, on three's bone matrices and bone inverses. Its loader also rescales
// WEIGHTS_0 to sum to 1 by itself, which is wrong when further sets carry the rest of the
// weight: with more than one set that rescaling is turned off.
import { readFileSync, writeFileSync } from "node:fs";
import { AnimationMixer, LoopOnce, Matrix4, SkinnedMesh, Vector3 } from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";

const args = process.argv.slice(2);
const manual = args[0] === "--manual";
if (manual) args.shift();
if (args.length < 3) {
  console.error("usage: node evaluate.mjs [--manual] FILE.glb OUT.f32 TIME...");
  process.exit(2);
}
const [file, out, ...timeArgs] = args;
const times = timeArgs.map(Number);
const bytes = readFileSync(file);
const data = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const jsonLength = bytes.readUInt32LE(12);
const json = JSON.parse(bytes.subarray(20, 20 + jsonLength).toString("utf8"));
const multiSet = json.meshes.some((m) => m.primitives.some((p) => "JOINTS_1" in p.attributes));
if (multiSet) SkinnedMesh.prototype.normalizeSkinWeights = function keepFileWeights() {};
const gltf = await new Promise((resolve, reject) =>
  new GLTFLoader().parse(data, "", resolve, reject));

let mesh = null;
gltf.scene.traverse((o) => { if (o.isSkinnedMesh && mesh === null) mesh = o; });
if (mesh === null) throw new Error(`${file}: no skinned mesh`);
const geometry = mesh.geometry;
const count = geometry.attributes.position.count;
const sets = [[geometry.attributes.skinIndex, geometry.attributes.skinWeight]];
for (let s = 1; geometry.attributes[`joints_${s}`]; s++) {
  sets.push([geometry.attributes[`joints_${s}`], geometry.attributes[`weights_${s}`]]);
}
const useThree = !manual && sets.length === 1;

const mixer = new AnimationMixer(gltf.scene);
if (gltf.animations.length) {
  const action = mixer.clipAction(gltf.animations[0]);
  action.setLoop(LoopOnce);
  action.clampWhenFinished = true;
  action.play();
}

const result = new Float32Array(times.length * count * 3);
const v = new Vector3();
const morphed = new Vector3();
const acc = new Vector3();
const tmp = new Vector3();
for (let f = 0; f < times.length; f++) {
  mixer.setTime(times[f]);
  gltf.scene.updateMatrixWorld(true);
  mesh.skeleton.update();
  const { bones, boneInverses } = mesh.skeleton;
  const boneMatrices = bones.map((b, i) => new Matrix4().multiplyMatrices(b.matrixWorld,
                                                                          boneInverses[i]));
  const position = geometry.attributes.position;
  const morphs = geometry.morphAttributes.position || [];
  const influences = mesh.morphTargetInfluences || [];
  for (let i = 0; i < count; i++) {
    if (useThree) {
      mesh.getVertexPosition(i, v);
    } else {
      morphed.fromBufferAttribute(position, i);
      for (let k = 0; k < morphs.length; k++) {
        if (influences[k] !== 0) morphed.addScaledVector(tmp.fromBufferAttribute(morphs[k], i),
                                                         influences[k]);
      }
      morphed.applyMatrix4(mesh.bindMatrix);
      acc.set(0, 0, 0);
      for (const [joints, weights] of sets) {
        for (let c = 0; c < 4; c++) {
          const w = weights.getComponent(i, c);
          if (w !== 0) {
            acc.addScaledVector(tmp.copy(morphed).applyMatrix4(
              boneMatrices[joints.getComponent(i, c)]), w);
          }
        }
      }
      v.copy(acc).applyMatrix4(mesh.bindMatrixInverse);
    }
    v.applyMatrix4(mesh.matrixWorld);
    result.set([v.x, v.y, v.z], (f * count + i) * 3);
  }
}
writeFileSync(out, Buffer.from(result.buffer));
process.stdout.write(JSON.stringify({
  vertices: count, frames: times.length, influenceSets: sets.length,
  morphTargets: (geometry.morphAttributes.position || []).length,
  path: useThree ? "three" : "manual",
}) + "\n");
